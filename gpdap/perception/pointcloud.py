"""Depth image -> point cloud: back-projection, workspace crop, rigid transform, voxel downsampling.

All vectorised numpy. Points are float32 (N, 3) [m]; colours (N, 3) uint8 travel alongside when
asked for. The camera frame is OpenCV's optical frame (x right, y down, z forward).

Back-projection uses a per-pixel ray grid ``(x/z, y/z)`` cached per (intrinsics, stride). When the
intrinsics carry distortion coefficients (OpenCV k1 k2 p1 p2 k3) the grid is undistorted once with
``cv2.undistortPoints``, so a point projected back through the same model lands on its pixel.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

from gpdap.drivers.camera import Intrinsics, RGBDFrame
from gpdap.errors import ConfigError


@lru_cache(maxsize=16)
def pixel_rays(intrinsics: Intrinsics, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Normalised ray coordinates of the pixels kept at ``stride`` -> (x/z, y/z), each (H', W') float32."""
    i = intrinsics
    u = np.arange(0, i.width, stride, dtype=np.float64)
    v = np.arange(0, i.height, stride, dtype=np.float64)
    uu, vv = np.meshgrid(u, v)  # (H', W') [px]
    if any(i.distortion):
        import cv2

        pix = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
        und = cv2.undistortPoints(pix, i.K, np.asarray(i.distortion, dtype=np.float64),
                                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12))
        rx, ry = und[:, 0, 0].reshape(uu.shape), und[:, 0, 1].reshape(uu.shape)
    else:
        rx, ry = (uu - i.cx) / i.fx, (vv - i.cy) / i.fy
    rx, ry = rx.astype(np.float32), ry.astype(np.float32)
    rx.setflags(write=False)
    ry.setflags(write=False)
    return rx, ry


def depth_to_points(depth: np.ndarray, intrinsics: Intrinsics, stride: int = 1,
                    color: np.ndarray | None = None):
    """Back-project a depth image (H, W) [m] (0 or non-finite = invalid) into the camera frame.

    Returns points (N, 3) float32 [m], or (points, colours (N, 3) uint8) when ``color`` is given.
    Pixels are kept every ``stride`` rows and columns, in row-major image order.
    """
    i = intrinsics
    if depth.shape != (i.height, i.width):
        raise ConfigError(f"depth is {depth.shape}, intrinsics expect ({i.height}, {i.width})")
    if not isinstance(stride, int) or stride < 1:
        raise ConfigError(f"stride must be a positive int, got {stride!r}")
    rx, ry = pixel_rays(intrinsics, stride)
    d = depth[::stride, ::stride] if stride > 1 else depth
    d = np.ascontiguousarray(d, dtype=np.float32).ravel()
    valid = d > 0  # NaN compares False
    valid &= d < np.inf
    idx = np.flatnonzero(valid)
    z = d[idx]
    pts = np.empty((z.size, 3), dtype=np.float32)
    np.multiply(rx.ravel()[idx], z, out=pts[:, 0])
    np.multiply(ry.ravel()[idx], z, out=pts[:, 1])
    pts[:, 2] = z
    if color is None:
        return pts
    if color.shape[:2] != depth.shape:
        raise ConfigError(f"color is {color.shape}, expected ({depth.shape[0]}, {depth.shape[1]}, 3)")
    c = color[::stride, ::stride] if stride > 1 else color
    return pts, c.reshape(-1, c.shape[-1])[idx]


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Map points (N, 3) from frame b into frame a with a 4x4 transform; keeps a float32/64 dtype.

    Uses ``cv2.transform`` (one pass, ~0.5 ms for 300k points; numpy's (N, 3) @ (3, 3) is 10-30x slower).
    """
    import cv2

    T = np.asarray(T_a_b, dtype=np.float64)
    if T.shape != (4, 4):
        raise ConfigError(f"transform must be 4x4, got {T.shape}")
    p = np.asarray(points_b)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ConfigError(f"points must be (N, 3), got {p.shape}")
    dt = p.dtype if p.dtype in (np.float32, np.float64) else np.dtype(np.float64)
    if len(p) == 0:
        return np.empty((0, 3), dtype=dt)
    p = np.ascontiguousarray(p, dtype=dt)
    return cv2.transform(p.reshape(-1, 1, 3), T[:3].astype(dt)).reshape(-1, 3)


def crop_mask(points: np.ndarray, lo, hi) -> np.ndarray:
    """(N,) bool: ``lo <= p <= hi`` on every axis (an axis-aligned box in the points' frame)."""
    import cv2

    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    if lo.shape != (3,) or hi.shape != (3,) or np.any(lo > hi):
        raise ConfigError(f"crop box needs lo <= hi, each of 3 values, got lo={lo.tolist()} hi={hi.tolist()}")
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    p = np.ascontiguousarray(points)
    if p.dtype not in (np.float32, np.float64):
        p = p.astype(np.float64)
    return cv2.inRange(p.reshape(-1, 1, 3), lo, hi).reshape(-1).view(bool)


def crop_box(points: np.ndarray, lo, hi, colors: np.ndarray | None = None):
    """The points (and colours) inside the box ``lo <= p <= hi`` [m], in their original order."""
    idx = np.flatnonzero(crop_mask(points, lo, hi))
    kept = np.take(points, idx, axis=0)  # take: ~4x faster than boolean row indexing
    if colors is None:
        return kept
    return kept, np.take(colors, idx, axis=0)


_DENSE_CELLS = 4_000_000  # voxel grids up to this many cells use bincount, larger ones a sort


def voxel_downsample(points: np.ndarray, voxel: float, colors: np.ndarray | None = None):
    """One point per occupied voxel of edge ``voxel`` [m]: the centroid (and the mean colour).

    Voxels are cells of the grid ``floor(p / voxel)``; output is ordered by cell (x fastest, then
    y, then z). Small grids (a cropped workspace) count with ``np.bincount`` over the dense grid;
    large ones fall back to a stable sort of the cell keys.
    """
    if not voxel > 0:
        raise ConfigError(f"voxel size must be > 0 m, got {voxel!r}")
    n = len(points)
    if n == 0:
        return (points[:0], colors[:0]) if colors is not None else points[:0]
    cells = [np.floor(points[:, k] / voxel).astype(np.int64) for k in range(3)]  # 3 x (N,)
    dims = []
    for c in cells:
        c -= c.min()
        dims.append(int(c.max()) + 1)
    keys = cells[0] + dims[0] * (cells[1] + dims[1] * cells[2])  # (N,)
    ncell = dims[0] * dims[1] * dims[2]
    if ncell <= _DENSE_CELLS:
        per_cell = np.bincount(keys, minlength=ncell)
        occupied = per_cell > 0
        lut = np.cumsum(occupied) - 1
        inv = lut[keys]  # (N,) voxel index of each point, voxels in key order
        counts = per_cell[occupied].astype(np.float64)
    else:
        order = np.argsort(keys, kind="stable")
        ks = keys[order]
        new = np.concatenate(([True], ks[1:] != ks[:-1]))
        inv = np.empty(n, dtype=np.int64)
        inv[order] = np.cumsum(new) - 1
        counts = np.bincount(inv).astype(np.float64)
    m = len(counts)
    centroids = np.empty((m, 3), dtype=points.dtype)
    for k in range(3):
        centroids[:, k] = np.bincount(inv, weights=points[:, k], minlength=m) / counts
    if colors is None:
        return centroids
    mean_c = np.empty((m, colors.shape[1]), dtype=colors.dtype)
    for k in range(colors.shape[1]):
        mean_c[:, k] = np.clip(np.rint(np.bincount(inv, weights=colors[:, k], minlength=m) / counts), 0, 255)
    return centroids, mean_c


def frame_to_cloud(frame: RGBDFrame, T_base_cam: np.ndarray, workspace_lo, workspace_hi,
                   voxel: float | None = None, *, stride: int = 1, with_color: bool = False):
    """An RGB-D frame -> the points inside the workspace box, in the base frame (N, 3) float32 [m].

    depth -> camera-frame points -> ``T_base_cam`` -> crop to [workspace_lo, workspace_hi] (base
    frame) -> optional voxel downsampling. With ``with_color`` returns (points, colours).
    """
    color = frame.color if with_color else None
    out = depth_to_points(frame.depth, frame.intrinsics, stride, color)
    pts_cam, cols = out if with_color else (out, None)
    pts = transform_points(T_base_cam, pts_cam)
    if with_color:
        pts, cols = crop_box(pts, workspace_lo, workspace_hi, cols)
    else:
        pts = crop_box(pts, workspace_lo, workspace_hi)
    if voxel is not None:
        res = voxel_downsample(pts, voxel, cols)
        pts, cols = res if with_color else (res, None)
    return (pts, cols) if with_color else pts
