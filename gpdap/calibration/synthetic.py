"""Synthetic ChArUco views for tests and benchmarks: the board warped through a known camera pose.

The board image is warped with the plane homography ``K [r1 r2 t]`` at ``supersample`` times the
camera resolution and averaged down (so edges are anti-aliased like a real lens), then blurred
and given sensor noise. Independent of MuJoCo: it checks detection and the solve on their own.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from gpdap.calibration.board import BoardConfig
from gpdap.drivers.camera import Intrinsics


@dataclass(frozen=True, kw_only=True)
class ImageNoise:
    blur_sigma_px: float = 0.6  # Gaussian optics blur [px]
    noise_sigma: float = 2.0  # sensor noise [grey levels of 255]
    background: int = 110  # grey level around the board


def render_view(board: BoardConfig, intrinsics: Intrinsics, T_cam_board: np.ndarray, *,
                noise: ImageNoise = ImageNoise(), rng: np.random.Generator | None = None,
                supersample: int = 2, margin_m: float = 0.01) -> np.ndarray:
    """An (H, W, 3) uint8 RGB image of the board (with its white print margin) seen from ``T_cam_board``."""
    rng = np.random.default_rng(0) if rng is None else rng
    s = int(supersample)
    W, H = intrinsics.width * s, intrinsics.height * s
    K = intrinsics.K.copy()
    K[:2] *= s
    K[0, 2] = (intrinsics.cx + 0.5) * s - 0.5  # pixel centres at integers at both resolutions
    K[1, 2] = (intrinsics.cy + 0.5) * s - 0.5
    # Board-image pixels per metre: about as fine as the nearest camera pixels, at least 2000.
    depth = max(float(T_cam_board[2, 3]) - 0.15, 0.05)
    ppm = max(2000.0, 1.5 * K[0, 0] / depth)
    tex, ppm, m_px = board.raster(ppm, margin_m)
    m = m_px / ppm  # [m]
    S = np.array([[1 / ppm, 0, 0.5 / ppm - m], [0, 1 / ppm, 0.5 / ppm - m], [0, 0, 1]])  # tex px -> board m
    P = K @ np.column_stack([T_cam_board[:3, 0], T_cam_board[:3, 1], T_cam_board[:3, 3]])
    Hm = P @ S
    mask = cv2.warpPerspective(np.full(tex.shape, 255, np.uint8), Hm, (W, H), flags=cv2.INTER_NEAREST)
    img = cv2.warpPerspective(tex, Hm, (W, H), flags=cv2.INTER_LINEAR)
    img = np.where(mask > 0, img, noise.background).astype(np.float32)
    img = cv2.resize(img, (intrinsics.width, intrinsics.height), interpolation=cv2.INTER_AREA)
    if noise.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), noise.blur_sigma_px)
    img += rng.normal(0.0, noise.noise_sigma, img.shape).astype(np.float32)
    grey = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return np.repeat(grey[:, :, None], 3, axis=2)


def look_at(eye: np.ndarray, target: np.ndarray, roll: float = 0.0, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """A camera pose T_world_cam at ``eye`` whose optical axis (+z) passes through ``target``,
    rotated by ``roll`` [rad] about that axis; image 'up' (-y) towards ``up`` at roll 0."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    u = np.asarray(up, float)
    if abs(z @ u) > 0.99:
        u = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(z, u)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])
    c, s_ = np.cos(roll), np.sin(roll)
    R = R @ np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = eye
    return T
