"""Find the ChArUco board in a colour image and estimate its pose in the camera frame.

OpenCV's ``CharucoDetector`` finds the markers and interpolates the chessboard corners; a view
is rejected when it has too few corners, the corners are collinear, or the pose fit leaves a
large reprojection error. The pose is ``solvePnP`` (IPPE for a plane, then Levenberg-Marquardt)
with the camera intrinsics.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from gpdap.calibration.board import BoardConfig
from gpdap.drivers.camera import Intrinsics
from gpdap.errors import ConfigError


@dataclass(frozen=True, kw_only=True)
class DetectionConfig:
    """Acceptance thresholds for one view."""

    min_corners: int = 10  # of the board's inner corners
    max_reprojection_px: float = 1.0  # RMS after the pose fit [px]

    def __post_init__(self):
        if self.min_corners < 4:
            raise ConfigError(f"min_corners must be >= 4 (a pose needs 4 points), got {self.min_corners}")
        if self.max_reprojection_px <= 0:
            raise ConfigError(f"max_reprojection_px must be > 0, got {self.max_reprojection_px}")


@dataclass(frozen=True)
class BoardView:
    """One detection. ``T_cam_board`` is None when the view was rejected; ``reason`` says why."""

    T_cam_board: np.ndarray | None  # (4, 4) [m]
    ids: np.ndarray  # (N,) ChArUco corner ids
    corners_px: np.ndarray  # (N, 2) [px]
    reprojection_px: float  # RMS [px]; inf when no pose
    reason: str = ""

    @property
    def accepted(self) -> bool:
        return self.T_cam_board is not None

    @property
    def n_corners(self) -> int:
        return int(len(self.ids))


def pose_to_T(rvec, tvec) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, dtype=float).reshape(3))[0]
    T[:3, 3] = np.asarray(tvec, dtype=float).reshape(3)
    return T


class BoardDetector:
    """Detects one board through one camera's intrinsics."""

    def __init__(self, board: BoardConfig, intrinsics: Intrinsics, config: DetectionConfig = DetectionConfig()):
        self.board = board
        self.config = config
        self.intrinsics = intrinsics
        self._cv_board = board.cv_board()
        self._K = intrinsics.K
        self._dist = np.asarray(intrinsics.distortion, dtype=float)
        self._detector = cv2.aruco.CharucoDetector(self._cv_board)
        self._corners3d = board.corners()  # (N, 3) [m]

    def detect(self, image: np.ndarray) -> BoardView:
        """``image``: (H, W, 3) uint8 RGB or (H, W) grey."""
        grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
        ch_corners, ch_ids, _, marker_ids = self._detector.detectBoard(grey)
        empty = np.zeros((0, 2))
        if ch_ids is None or len(ch_ids) == 0:
            n_markers = 0 if marker_ids is None else len(marker_ids)
            return BoardView(None, np.zeros(0, int), empty, np.inf, f"no board corners ({n_markers} markers seen)")
        ids = ch_ids.reshape(-1).astype(int)
        px = ch_corners.reshape(-1, 2).astype(float)
        if len(ids) < self.config.min_corners:
            return BoardView(None, ids, px, np.inf, f"{len(ids)} corners < {self.config.min_corners}")
        if self._cv_board.checkCharucoCornersCollinear(ch_ids):
            return BoardView(None, ids, px, np.inf, "corners are collinear")
        obj = self._corners3d[ids]
        ok, rvec, tvec = cv2.solvePnP(obj, px, self._K, self._dist, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            return BoardView(None, ids, px, np.inf, "solvePnP failed")
        rvec, tvec = cv2.solvePnPRefineLM(obj, px, self._K, self._dist, rvec, tvec)
        proj = cv2.projectPoints(obj, rvec, tvec, self._K, self._dist)[0].reshape(-1, 2)
        rms = float(np.sqrt(np.mean(np.sum((proj - px) ** 2, axis=1))))
        if rms > self.config.max_reprojection_px:
            return BoardView(None, ids, px, rms, f"reprojection {rms:.2f} px > {self.config.max_reprojection_px} px")
        T = pose_to_T(rvec, tvec)
        if T[2, 3] <= 0:
            return BoardView(None, ids, px, rms, "board behind the camera")
        return BoardView(T, ids, px, rms)
