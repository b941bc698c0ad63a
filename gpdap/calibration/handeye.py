"""Eye-in-hand solve: all five ``cv2.calibrateHandEye`` methods, their spread, a held-out check.

Inputs per accepted view i: the flange pose ``T_base_flange[i]`` (FK of the measured joints) and
the board pose ``T_cam_board[i]`` (solvePnP). Unknown: ``X = T_flange_cam``; the board is fixed, so
``T_base_board = T_base_flange[i] @ X @ T_cam_board[i]`` for every i.

Validation: the views are split into a training and a held-out test set; each method is solved on
the training views, the board pose in the base frame is estimated from them, and that prediction is
compared with what every test view observes (error at the board centre [m], rotation [deg]).
The method with the smallest held-out error wins and is re-solved on all views.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from gpdap.errors import CalibrationError, ConfigError

HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
MIN_VIEWS = 3  # the solve needs at least two relative motions with distinct axes


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix [deg], robust near 0 and 180."""
    return float(np.rad2deg(Rotation.from_matrix(R).magnitude()))


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation distance [m], rotation angle [deg]) between two 4x4 poses."""
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), rotation_angle_deg(T_a[:3, :3].T @ T_b[:3, :3])


def solve_hand_eye(T_base_flange: np.ndarray, T_cam_board: np.ndarray, method: str) -> np.ndarray:
    """``T_flange_cam`` from (N, 4, 4) flange poses and (N, 4, 4) board poses with one OpenCV method."""
    if method not in HAND_EYE_METHODS:
        raise ConfigError(f"hand-eye method {method!r} is unknown; expected one of {', '.join(HAND_EYE_METHODS)}")
    if len(T_base_flange) != len(T_cam_board) or len(T_base_flange) < MIN_VIEWS:
        raise CalibrationError(f"hand-eye needs >= {MIN_VIEWS} paired views, got {len(T_base_flange)} flange "
                               f"and {len(T_cam_board)} board poses")
    R, t = cv2.calibrateHandEye(
        [T[:3, :3] for T in T_base_flange], [T[:3, 3] for T in T_base_flange],
        [T[:3, :3] for T in T_cam_board], [T[:3, 3] for T in T_cam_board],
        method=HAND_EYE_METHODS[method])
    X = np.eye(4)
    # Re-orthonormalise: some methods return a rotation that is orthonormal only to ~1e-7.
    X[:3, :3] = Rotation.from_matrix(R).as_matrix()
    X[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    if not np.all(np.isfinite(X)):
        raise CalibrationError(f"hand-eye method {method} returned NaN (degenerate motions: rotate the wrist "
                               f"about more than one axis)")
    return X


def board_in_base(T_base_flange: np.ndarray, T_cam_board: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Each view's board pose in the base frame, (N, 4, 4)."""
    return np.einsum("nij,jk,nkl->nil", T_base_flange, X, T_cam_board)


def mean_pose(Ts: np.ndarray) -> np.ndarray:
    """Chordal mean of (N, 4, 4) poses."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_matrix(Ts[:, :3, :3]).mean().as_matrix()
    T[:3, 3] = Ts[:, :3, 3].mean(axis=0)
    return T


def board_residuals(T_base_board: np.ndarray, T_ref: np.ndarray, centre: np.ndarray) -> tuple[float, float]:
    """RMS distance of the board centre [m] and RMS rotation [deg] of (N, 4, 4) poses from ``T_ref``."""
    c = np.r_[centre, 1.0]
    d = (T_base_board @ c)[:, :3] - (T_ref @ c)[:3]
    ang = Rotation.from_matrix(np.einsum("ji,njk->nik", T_ref[:3, :3], T_base_board[:, :3, :3])).magnitude()
    return float(np.sqrt(np.mean(np.sum(d ** 2, axis=1)))), float(np.rad2deg(np.sqrt(np.mean(ang ** 2))))


def split_views(n: int, test_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A reproducible train/test split of n views; at least MIN_VIEWS train and one test view."""
    n_test = int(round(n * test_fraction))
    n_test = max(1, min(n_test, n - MIN_VIEWS))
    order = np.random.default_rng(seed).permutation(n)
    return np.sort(order[n_test:]), np.sort(order[:n_test])


@dataclass(frozen=True)
class MethodResult:
    method: str
    T_flange_cam: np.ndarray  # (4, 4), solved on all views
    validation_translation_m: float  # held-out RMS board-centre error [m]
    validation_rotation_deg: float  # held-out RMS board rotation error [deg]
    consistency_translation_m: float  # all views, in-sample RMS [m]
    consistency_rotation_deg: float


@dataclass(frozen=True)
class HandEyeReport:
    results: dict  # method -> MethodResult
    best: str
    n_views: int
    n_train: int
    n_test: int
    spread_translation_m: float  # largest distance between two methods' translations [m]
    spread_rotation_deg: float  # largest angle between two methods' rotations [deg]
    T_base_board: np.ndarray = field(repr=False)  # (4, 4) from the best method, all views

    @property
    def best_result(self) -> MethodResult:
        return self.results[self.best]

    @property
    def T_flange_cam(self) -> np.ndarray:
        return self.best_result.T_flange_cam


def calibrate_hand_eye(T_base_flange, T_cam_board, board_centre, *, methods=tuple(HAND_EYE_METHODS),
                       test_fraction: float = 0.25, seed: int = 0) -> HandEyeReport:
    """Solve with every method, validate on held-out views, pick the smallest held-out error."""
    A = np.asarray(T_base_flange, dtype=float)
    B = np.asarray(T_cam_board, dtype=float)
    n = len(A)
    if n < MIN_VIEWS + 1:
        raise CalibrationError(f"hand-eye with validation needs >= {MIN_VIEWS + 1} accepted views, got {n}; "
                               f"add poses or check that the board is visible")
    if not 0 < test_fraction < 1:
        raise ConfigError(f"test_fraction must be in (0, 1), got {test_fraction}")
    centre = np.asarray(board_centre, dtype=float)
    train, test = split_views(n, test_fraction, seed)
    results = {}
    for m in methods:
        X_train = solve_hand_eye(A[train], B[train], m)
        T_pred = mean_pose(board_in_base(A[train], B[train], X_train))
        vt, vr = board_residuals(board_in_base(A[test], B[test], X_train), T_pred, centre)
        X = solve_hand_eye(A, B, m)
        Tb = board_in_base(A, B, X)
        ct, cr = board_residuals(Tb, mean_pose(Tb), centre)
        results[m] = MethodResult(m, X, vt, vr, ct, cr)
    # Held-out translation error decides; rotation (1 deg ~ 1 mm) breaks near-ties.
    best = min(results, key=lambda k: results[k].validation_translation_m
               + 1e-3 * results[k].validation_rotation_deg)
    Xs = [r.T_flange_cam for r in results.values()]
    st = max((np.linalg.norm(a[:3, 3] - b[:3, 3]) for a in Xs for b in Xs), default=0.0)
    sr = max((rotation_angle_deg(a[:3, :3].T @ b[:3, :3]) for a in Xs for b in Xs), default=0.0)
    T_base_board = mean_pose(board_in_base(A, B, results[best].T_flange_cam))
    return HandEyeReport(results, best, n, len(train), len(test), float(st), float(sr), T_base_board)
