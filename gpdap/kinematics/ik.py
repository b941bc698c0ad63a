"""Inverse kinematics of the PiPER: a geometric guess refined by damped least squares.

The PiPER has a spherical wrist (a4 = a5 = d5 = 0), so the wrist centre (the flange origin
moved back d6 along the flange z axis) fixes J1..J3 and the wrist orientation fixes J4..J6 as
Z-Y-Z Euler angles. :func:`solve_ik` tries, in order:

1. the closed-form candidates (up to 8) that lie inside the joint limits, nearest to the seed
   first, each polished by a few damped-least-squares (DLS) iterations;
2. DLS from the seed, then from random in-limit restarts (for poses the closed form misses,
   e.g. at a limit, and to find the closest approach to an unreachable pose).

Every returned ``q`` is inside ``JOINT_LIMITS``. ``success`` means position error < 0.1 mm and
rotation error < 0.1 deg; otherwise the best (smallest-error) in-limit ``q`` comes back with
``success=False`` -- a wrong answer is never claimed good.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from gpdap.errors import ConfigError, GpdapError
from gpdap.kinematics.fk import _data, _frame_id
from gpdap.kinematics.model import (
    DH_A,
    DH_D,
    JOINT_LOWER,
    JOINT_UPPER,
    PiperModel,
    default_model,
)

POS_TOL = 1e-4  # [m] success threshold on the position error
ROT_TOL = np.deg2rad(0.1)  # [rad] success threshold on the rotation error
_TWO_PI = 2.0 * np.pi
_LOCAL = pin.ReferenceFrame.LOCAL


class KinematicsError(GpdapError):
    """A kinematic request that cannot be met (e.g. a Cartesian line through an unreachable pose)."""


@dataclass(frozen=True)
class IKResult:
    """The IK answer: ``q`` (6,) [rad] in limits, and how well it reaches the target."""

    q: np.ndarray  # (6,) [rad]
    success: bool
    position_error: float  # [m]
    rotation_error: float  # [rad]
    iterations: int  # DLS iterations spent (all attempts)


# ----------------------------------------------------------------------------------------------
# closed form (spherical wrist)
# ----------------------------------------------------------------------------------------------
_A2, _A3, _D1, _D4, _D6 = DH_A[2], DH_A[3], DH_D[0], DH_D[3], DH_D[5]
_L34 = np.hypot(_A3, _D4)
_PHI34 = np.arctan2(_D4, _A3)


def _wrap_into_limits(v: float, j: int) -> float | None:
    """``v`` or ``v -/+ 2 pi`` inside joint j's range, or None."""
    for c in (v, v - _TWO_PI, v + _TWO_PI):
        if JOINT_LOWER[j] - 1e-9 <= c <= JOINT_UPPER[j] + 1e-9:
            return min(max(c, JOINT_LOWER[j]), JOINT_UPPER[j])
    return None


def analytic_candidates(T_base_flange: np.ndarray, pm: PiperModel, q_hint: np.ndarray) -> list[np.ndarray]:
    """All closed-form in-limit joint vectors for a flange pose (possibly empty)."""
    off = np.asarray(pm.theta_offset)
    R = T_base_flange[:3, :3]
    pw = T_base_flange[:3, 3] - _D6 * R[:, 2]  # wrist centre in base [m]
    rxy = np.hypot(pw[0], pw[1])
    Y = _D1 - pw[2]
    K = (rxy * rxy + Y * Y - _A2 * _A2 - _L34 * _L34) / (2.0 * _A2)
    if abs(K) > _L34 * (1.0 + 1e-12):
        return []
    acos = np.arccos(np.clip(K / _L34, -1.0, 1.0))
    q1a = np.arctan2(pw[1], pw[0]) if rxy > 1e-9 else q_hint[0]
    out = []
    for q1, X in ((q1a, rxy), (q1a + np.pi, -rxy)):
        q1 = _wrap_into_limits(np.arctan2(np.sin(q1), np.cos(q1)), 0)
        if q1 is None:
            continue
        for th3 in (_PHI34 + acos, _PHI34 - acos):
            x = _A2 + _A3 * np.cos(th3) + _D4 * np.sin(th3)
            y = _A3 * np.sin(th3) - _D4 * np.cos(th3)
            th2 = np.arctan2(Y, X) - np.arctan2(y, x)
            q2 = _wrap_into_limits(np.arctan2(np.sin(th2 - off[1]), np.cos(th2 - off[1])), 1)
            q3 = _wrap_into_limits(np.arctan2(np.sin(th3 - off[2]), np.cos(th3 - off[2])), 2)
            if q2 is None or q3 is None:
                continue
            out.extend(_wrist(R, q1, q2, q3, pm, q_hint))
    return out


def _wrist(R06: np.ndarray, q1: float, q2: float, q3: float, pm: PiperModel, q_hint) -> list[np.ndarray]:
    d = _data(pm)
    q = np.array([q1, q2, q3, 0.0, 0.0, 0.0])
    pin.forwardKinematics(pm.model, d, q)
    R03 = d.oMi[3].rotation
    # R36 = Rx(90) Rz(q4) Rx(-90) Rz(q5) Rx(90) Rz(q6) = Rx(90) * ZYZ(q4, q5, q6)
    M = _RX90T @ R03.T @ R06
    c5 = np.clip(M[2, 2], -1.0, 1.0)
    s5 = np.hypot(M[0, 2], M[1, 2])
    sols = []
    if s5 < 1e-9:  # wrist singular: only q4 + q6 (c5 = 1) is defined; keep q4 from the hint
        q4 = q_hint[3]
        q46 = np.arctan2(M[1, 0], M[0, 0])
        sols.append((q4, 0.0 if c5 > 0 else np.pi, q46 - q4 if c5 > 0 else q4 - q46))
    else:
        for sgn in (1.0, -1.0):
            q5 = np.arctan2(sgn * s5, c5)
            q4 = np.arctan2(sgn * M[1, 2], sgn * M[0, 2])
            q6 = np.arctan2(sgn * M[2, 1], -sgn * M[2, 0])
            sols.append((q4, q5, q6))
    out = []
    for q4, q5, q6 in sols:
        w = [_wrap_into_limits(np.arctan2(np.sin(v), np.cos(v)), j) for v, j in ((q4, 3), (q5, 4), (q6, 5))]
        if None not in w:
            out.append(np.array([q1, q2, q3, *w]))
    return out


_RX90T = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # Rx(90 deg)^T


# ----------------------------------------------------------------------------------------------
# damped least squares
# ----------------------------------------------------------------------------------------------
def _dls(pm: PiperModel, fid: int, oMdes: pin.SE3, q: np.ndarray, max_iters: int, damping: float):
    """Projected DLS from ``q``; returns (q, pos_err, rot_err, iterations)."""
    model, d = pm.model, _data(pm)
    lam = damping * np.eye(6)
    it = 0
    while True:
        J = pin.computeFrameJacobian(model, d, q, fid, _LOCAL)  # also updates d.oMf (FK)
        iMd = d.oMf[fid].actInv(oMdes)
        err = pin.log6(iMd).vector  # (6,) local twist to the target: v then w
        pe, re = np.linalg.norm(iMd.translation), np.linalg.norm(err[3:])
        if (pe < 0.2 * POS_TOL and re < 0.2 * ROT_TOL) or it >= max_iters:
            return q, pe, re, it
        dq = J.T @ np.linalg.solve(J @ J.T + lam, err)
        n = np.abs(dq).max()
        if n > 0.5:  # keep steps small far from the answer
            dq *= 0.5 / n
        q = np.clip(q + dq, JOINT_LOWER, JOINT_UPPER)
        it += 1


def _pose_error(pm: PiperModel, fid: int, oMdes: pin.SE3, q: np.ndarray) -> tuple[float, float]:
    d = _data(pm)
    pin.forwardKinematics(pm.model, d, q)
    iMd = pin.updateFramePlacement(pm.model, d, fid).actInv(oMdes)
    return float(np.linalg.norm(iMd.translation)), float(np.linalg.norm(pin.log3(iMd.rotation)))


def solve_ik(
    T_base_tcp,
    q_seed,
    *,
    frame: str = "tcp",
    max_iters: int = 60,
    restarts: int = 8,
    damping: float = 1e-6,
    seed: int = 0,
    model: PiperModel | None = None,
) -> IKResult:
    """Joint vector reaching ``T_base_tcp`` (4x4 pose of ``frame`` in base), nearest to ``q_seed``.

    ``max_iters`` bounds each DLS attempt, ``restarts`` the random restarts after the closed-form
    candidates and the seeded attempt; ``seed`` makes the restarts repeatable.
    """
    pm = model or default_model()
    fid = _frame_id(pm, frame)
    T = np.asarray(T_base_tcp, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ConfigError(f"an IK target is a finite 4x4 homogeneous transform, got shape {T.shape}")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
        raise ConfigError("the IK target's rotation block is not a rotation matrix (orthonormal, det +1)")
    q_seed = np.asarray(q_seed, dtype=float).reshape(-1)
    if q_seed.shape != (6,) or not np.all(np.isfinite(q_seed)):
        raise ConfigError(f"q_seed must be 6 finite joint angles [rad], got shape {q_seed.shape}")
    q_seed = np.clip(q_seed, JOINT_LOWER, JOINT_UPPER)
    oMdes = pin.SE3(R.copy(), T[:3, 3].copy())
    offset = pm.tcp_offset if frame == "tcp" else 0.0
    T_flange = T.copy()
    T_flange[:3, 3] -= offset * R[:, 2]

    best = (np.inf, q_seed, np.inf, np.inf)  # (score, q, pe, re)
    iters = 0

    def attempt(q0: np.ndarray, n: int) -> bool:
        nonlocal best, iters
        q, pe, re, it = _dls(pm, fid, oMdes, q0, n, damping)
        iters += it
        score = pe + 0.1 * re  # [m]; 1 rad weighs like 0.1 m
        if score < best[0]:
            best = (score, q, pe, re)
        return pe < POS_TOL and re < ROT_TOL

    cands = analytic_candidates(T_flange, pm, q_seed)
    cands.sort(key=lambda c: float(np.sum((c - q_seed) ** 2)))
    ok = any(attempt(c, 5) for c in cands)
    if not ok:
        ok = attempt(q_seed, max_iters)
    rng = np.random.default_rng(seed)
    for _ in range(0 if ok else restarts):
        if attempt(rng.uniform(JOINT_LOWER, JOINT_UPPER), max_iters):
            ok = True
            break
    _, q, _, _ = best
    pe, re = _pose_error(pm, fid, oMdes, q)
    return IKResult(q=q.copy(), success=bool(pe < POS_TOL and re < ROT_TOL),
                    position_error=pe, rotation_error=re, iterations=iters)
