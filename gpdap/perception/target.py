"""Where the target is, without ground truth: the region of interest (ROI) and its locators.

* ``layout``: the scene spec's target box, which the operator laid out from ``gpdap scene --png``
  (the same spec the mock was built from; the ROI is the box inflated by a margin).
* ``color``: an HSV mask of the target's colour in the wrist image, back-projected with the depth
  into the base frame and accumulated over frames; the ROI is the robust bounding box of those
  points, extended down to the table (objects rest on it). Until the target has been seen, there
  is no ROI (``None``).

Both run in the mock and on the real arm; the mock's metrics use ground truth separately.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from gpdap.errors import ConfigError

LOCATORS = ("layout", "color")


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class TargetROI:
    """An oriented box in the base frame: centre [m], full size [m], yaw [rad], margin [m] added per side."""

    center: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0
    margin: float = 0.02

    def __post_init__(self):
        c, s = np.asarray(self.center, float), np.asarray(self.size, float)
        if c.shape != (3,) or s.shape != (3,) or not np.all(np.isfinite(c)) or np.any(s < 0) or self.margin < 0:
            raise ConfigError(f"TargetROI needs a finite 3-vector centre and non-negative size/margin, "
                              f"got {self.center}, {self.size}, {self.margin}")

    @property
    def center_array(self) -> np.ndarray:
        return np.asarray(self.center, float)

    @property
    def half(self) -> np.ndarray:
        return 0.5 * np.asarray(self.size, float) + self.margin  # (3,) [m] with the margin

    def contains(self, points) -> np.ndarray:
        """(N,) bool: which base-frame points (N, 3) lie in the ROI (margin included)."""
        p = np.atleast_2d(np.asarray(points, float))
        local = (p - self.center_array) @ _rot_z(self.yaw)  # rows: R^T (p - c)
        return np.all(np.abs(local) <= self.half, axis=1)

    def surface_points(self, n: int = 6) -> np.ndarray:
        """(M, 3) points on the box's top and four sides (no margin; the bottom rests on the table)."""
        h = 0.5 * np.asarray(self.size, float)
        u = np.linspace(-1, 1, n)
        a, b = [g.ravel() for g in np.meshgrid(u, u)]
        one = np.ones_like(a)
        faces = [np.c_[a * h[0], b * h[1], one * h[2]]]
        for sgn in (-1, 1):
            faces.append(np.c_[sgn * one * h[0], a * h[1], b * h[2]])
            faces.append(np.c_[a * h[0], sgn * one * h[1], b * h[2]])
        local = np.unique(np.vstack(faces).round(9), axis=0)
        return local @ _rot_z(self.yaw).T + self.center_array

    def to_dict(self) -> dict:
        return {"center": list(map(float, self.center)), "size": list(map(float, self.size)),
                "yaw": float(self.yaw), "margin": float(self.margin)}


class LayoutTarget:
    """The ROI from the scene spec's target box (a dict with ``center``, ``size``, ``yaw``)."""

    name = "layout"

    def __init__(self, target: dict, margin: float = 0.02):
        try:
            self.roi = TargetROI(tuple(target["center"]), tuple(target["size"]), float(target.get("yaw", 0.0)), margin)
        except (KeyError, TypeError) as e:
            raise ConfigError(f"the scene spec's target needs center, size and yaw: {e}") from None

    def update(self, frame, T_base_cam) -> TargetROI:
        return self.roi


# Red in OpenCV HSV (H in 0..180 wraps at red): two bands.
RED_HSV = (((0, 120, 60), (8, 255, 255)), ((172, 120, 60), (180, 255, 255)))


class ColorTarget:
    """The ROI from an HSV colour mask of the wrist image, back-projected with depth."""

    name = "color"

    def __init__(self, hsv_ranges=RED_HSV, min_pixels: int = 25, voxel: float = 0.004, margin: float = 0.02,
                 max_depth: float = 0.6):
        self.hsv_ranges = tuple(hsv_ranges)
        self.min_pixels, self.voxel, self.margin, self.max_depth = int(min_pixels), float(voxel), float(margin), float(max_depth)
        self._keys: np.ndarray | None = None  # (M, 3) int voxel indices of the target points seen so far
        self._pts: np.ndarray | None = None  # (M, 3) [m] base
        self.roi: TargetROI | None = None

    def mask(self, color: np.ndarray) -> np.ndarray:
        """(H, W) bool: pixels of the target's colour in an RGB image."""
        hsv = cv2.cvtColor(color, cv2.COLOR_RGB2HSV)
        m = np.zeros(color.shape[:2], bool)
        for lo, hi in self.hsv_ranges:
            m |= cv2.inRange(hsv, np.array(lo, np.uint8), np.array(hi, np.uint8)) > 0
        return m

    def update(self, frame, T_base_cam) -> TargetROI | None:
        m = self.mask(frame.color) & (frame.depth > 0) & (frame.depth < self.max_depth)
        v, u = np.nonzero(m)
        if len(u) >= self.min_pixels:
            K = frame.intrinsics
            z = frame.depth[v, u].astype(float)
            pc = np.c_[(u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z]  # (N, 3) cam [m]
            pb = pc @ np.asarray(T_base_cam)[:3, :3].T + np.asarray(T_base_cam)[:3, 3]
            keys = np.floor(pb / self.voxel).astype(np.int64)
            self._keys = keys if self._keys is None else np.vstack([self._keys, keys])
            self._pts = pb if self._pts is None else np.vstack([self._pts, pb])
            _, first = np.unique(self._keys, axis=0, return_index=True)  # one point per voxel
            self._keys, self._pts = self._keys[first], self._pts[first]
            pts = self._pts
            lo, hi = np.percentile(pts, 2, axis=0), np.percentile(pts, 98, axis=0)
            lo[2] = 0.0  # the object rests on the table (z = 0)
            self.roi = TargetROI(tuple((lo + hi) / 2), tuple(np.maximum(hi - lo, 0.01)), 0.0, self.margin)
        return self.roi


def make_locator(name: str, scene: dict | None = None, **kw):
    """``layout`` (needs the scene spec's ``target``) or ``color``."""
    if name == "layout":
        if not scene or "target" not in scene:
            raise ConfigError("--target-from layout needs a scene spec with a target box")
        return LayoutTarget(scene["target"], **kw)
    if name == "color":
        return ColorTarget(**kw)
    raise ConfigError(f"unknown target locator {name!r}; choose one of {', '.join(LOCATORS)}")
