"""Calibration poses: a diverse set of reachable, collision-free wrist poses that face the board.

Candidate camera poses lie on a spherical cap over the board centre (distance, tilt from the
board normal, azimuth) with a roll about the optical axis, so the relative motions rotate about
all three axes (as the OpenCV hand-eye notes and easy_handeye recommend: hand-eye is ill-posed
when every motion turns about one axis). Each candidate becomes a flange target through a
nominal mount, is solved with :func:`gpdap.kinematics.solve_ik`, and kept when it is in limits,
collision-free, its straight joint-space move from the previous pose is collision-free, and the
whole board projects into the image. A greedy farthest-point pick over the camera orientation
relative to the board makes the set diverse; the visit order is nearest-neighbour in joint space.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from gpdap.calibration.board import BoardConfig
from gpdap.calibration.synthetic import look_at
from gpdap.drivers.camera import Intrinsics
from gpdap.errors import CalibrationError, ConfigError
from gpdap.kinematics import JOINT_LOWER, JOINT_UPPER, forward_kinematics, solve_ik


@dataclass(frozen=True, kw_only=True)
class PosePlanConfig:
    distance: tuple[float, float] = (0.20, 0.32)  # camera to board centre [m]
    tilt_deg: tuple[float, float] = (10.0, 55.0)  # optical axis from the board normal [deg]
    azimuth_deg: float = 60.0  # half-width of the azimuths on the base's side of the board [deg]
    roll_deg: float = 80.0  # max roll about the optical axis from 'image up = away from the base' [deg]
    aim_jitter: float = 0.02  # aim point offset from the board centre [m]
    candidates: int = 30  # at most this many samples per pose asked for
    pool: float = 2.0  # stop sampling once this many feasible poses per pose asked for are found
    image_margin_px: float = 15.0  # board corners must project this far inside the image
    min_camera_height: float = 0.12  # camera above the table [m]
    joint_margin: float = 0.05  # stay this far inside the joint limits [rad]
    path_samples: int = 12  # collision checks along each joint-space move

    def __post_init__(self):
        if not 0.05 <= self.distance[0] <= self.distance[1] <= 1.0:
            raise ConfigError(f"distance range must be 0.05 <= lo <= hi <= 1.0 m, got {self.distance}")
        if not 0.0 <= self.tilt_deg[0] <= self.tilt_deg[1] < 80.0:
            raise ConfigError(f"tilt range must be 0 <= lo <= hi < 80 deg, got {self.tilt_deg}")
        if self.candidates < 1:
            raise ConfigError(f"candidates must be >= 1, got {self.candidates}")


@dataclass(frozen=True)
class PosePlan:
    q: np.ndarray  # (N, 6) [rad], in visit order
    T_base_cam: np.ndarray  # (N, 4, 4) nominal camera poses
    n_candidates: int
    n_feasible: int


def _board_visible(board: BoardConfig, K: Intrinsics, T_cam_board: np.ndarray, margin: float) -> bool:
    w, h = board.size
    p = T_cam_board @ np.array([[0, 0, 0, 1], [w, 0, 0, 1], [w, h, 0, 1], [0, h, 0, 1]], float).T
    if np.any(p[2] < 0.05):
        return False
    u = K.fx * p[0] / p[2] + K.cx
    v = K.fy * p[1] / p[2] + K.cy
    return bool(np.all((u > margin) & (u < K.width - margin) & (v > margin) & (v < K.height - margin)))


def _rot_dist(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(Rotation.from_matrix(Ra.T @ Rb).magnitude())


def plan_poses(n: int, board: BoardConfig, T_base_board: np.ndarray, T_flange_cam: np.ndarray,
               intrinsics: Intrinsics, q_start, *, collision=None, config: PosePlanConfig = PosePlanConfig(),
               seed: int = 0) -> PosePlan:
    """``n`` joint vectors whose camera (through the nominal mount ``T_flange_cam``) sees the board.

    ``collision``: a :class:`gpdap.kinematics.collision.CollisionChecker` (or anything with
    ``check(q).colliding``); None skips the collision test.
    """
    if n < 4:
        raise ConfigError(f"--poses must be >= 4 (3 to solve, 1 to validate), got {n}")
    rng = np.random.default_rng(seed)
    T_base_board = np.asarray(T_base_board, float)
    w, h = board.size
    centre = (T_base_board @ np.array([w / 2, h / 2, 0.0, 1.0]))[:3]
    normal = -T_base_board[:3, 2]  # the printed face looks along board -z
    # The PiPER's wrist (J5 within +-70 deg) looks at a table board from the base's side, outwards:
    # azimuths are centred on the direction from the board back to the base, and zero roll puts
    # image 'up' away from the base (as at READY_Q).
    away = np.array([centre[0], centre[1], 0.0])
    away = away - normal * (away @ normal)
    if np.linalg.norm(away) < 1e-6:
        away = T_base_board[:3, 0] - normal * (T_base_board[:3, 0] @ normal)
    up_hint = away / np.linalg.norm(away)
    X_inv = np.linalg.inv(T_flange_cam)
    lo, hi = JOINT_LOWER + config.joint_margin, JOINT_UPPER - config.joint_margin
    q_start = np.asarray(q_start, float)
    e1 = -up_hint  # in the board plane, towards the base
    e2 = np.cross(normal, e1)
    n_cand = 0
    feas_q, feas_T = [], []
    while n_cand < config.candidates * n and len(feas_q) < config.pool * n:
        n_cand += 1
        d = rng.uniform(*config.distance)
        tilt = np.deg2rad(rng.uniform(*config.tilt_deg))
        az = np.deg2rad(rng.uniform(-config.azimuth_deg, config.azimuth_deg))
        eye = centre + d * (np.cos(tilt) * normal + np.sin(tilt) * (np.cos(az) * e1 + np.sin(az) * e2))
        if eye[2] < config.min_camera_height:
            continue
        aim = centre + config.aim_jitter * rng.uniform(-1, 1) * e1 + config.aim_jitter * rng.uniform(-1, 1) * e2
        T_base_cam = look_at(eye, aim, roll=np.deg2rad(rng.uniform(-config.roll_deg, config.roll_deg)), up=up_hint)
        if not _board_visible(board, intrinsics, np.linalg.inv(T_base_cam) @ T_base_board, config.image_margin_px):
            continue
        ik = solve_ik(T_base_cam @ X_inv, q_start, frame="flange", restarts=1, seed=int(rng.integers(1 << 30)))
        if not ik.success or np.any(ik.q < lo) or np.any(ik.q > hi):
            continue
        if collision is not None and collision.check(ik.q).colliding:
            continue
        feas_q.append(ik.q)
        feas_T.append(forward_kinematics(ik.q, "flange") @ T_flange_cam)
    if len(feas_q) < n:
        raise CalibrationError(f"only {len(feas_q)} of {n_cand} candidate poses facing the board are reachable "
                               f"and collision-free, {n} needed; move the board nearer the arm (about 0.38 m "
                               f"in front of the base) or ask for fewer --poses")
    Q, Ts = np.array(feas_q), np.array(feas_T)
    # Greedy farthest-point over camera orientation relative to the board (+ position, 1 rad ~ 0.2 m).
    R_rel = np.einsum("ji,njk->nik", T_base_board[:3, :3], Ts[:, :3, :3])
    chosen = [int(np.argmin(np.abs(Q - q_start).max(axis=1)))]  # start near the arm
    dmin = np.full(len(Q), np.inf)
    while len(chosen) < n:
        k = chosen[-1]
        for i in range(len(Q)):
            dmin[i] = min(dmin[i], _rot_dist(R_rel[k], R_rel[i]) + np.linalg.norm(Ts[k, :3, 3] - Ts[i, :3, 3]) / 0.2)
        dmin[chosen] = -1.0
        chosen.append(int(np.argmax(dmin)))
    order = _visit_order(Q[chosen], q_start, collision, config.path_samples)
    idx = [chosen[i] for i in order]
    return PosePlan(Q[idx], Ts[idx], n_cand, len(feas_q))


def _path_free(qa, qb, collision, samples) -> bool:
    if collision is None:
        return True
    return not any(collision.check(qa + s * (qb - qa)).colliding for s in np.linspace(0, 1, samples)[1:-1])


def _visit_order(Q: np.ndarray, q_start: np.ndarray, collision, samples: int) -> list[int]:
    """Nearest-neighbour order in joint space, preferring moves whose straight path is collision-free."""
    left = list(range(len(Q)))
    order, q = [], q_start
    while left:
        dist = [float(np.abs(Q[i] - q).max()) for i in left]
        ranked = [left[j] for j in np.argsort(dist)]
        nxt = next((i for i in ranked if _path_free(q, Q[i], collision, samples)), ranked[0])
        order.append(nxt)
        left.remove(nxt)
        q = Q[nxt]
    return order
