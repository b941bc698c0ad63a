"""Forward kinematics and Jacobians of the PiPER (pinocchio under the hood)."""
from __future__ import annotations

import threading

import numpy as np
import pinocchio as pin

from gpdap.errors import ConfigError
from gpdap.kinematics.model import PiperModel, default_model

FRAMES = ("flange", "tcp")
_local = threading.local()


def _data(pm: PiperModel) -> pin.Data:
    """One pinocchio Data per thread and model (Data is not thread-safe)."""
    cache = getattr(_local, "cache", None)
    if cache is None:
        cache = _local.cache = {}
    d = cache.get(id(pm.model))
    if d is None:
        d = cache[id(pm.model)] = pm.model.createData()
    return d


def _frame_id(pm: PiperModel, frame: str) -> int:
    if frame not in FRAMES:
        raise ConfigError(f"unknown frame {frame!r}: expected one of {', '.join(FRAMES)}")
    return pm.tcp_id if frame == "tcp" else pm.flange_id


def _as_q(q) -> np.ndarray:
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (6,):
        raise ConfigError(f"a joint vector has 6 entries (J1..J6, rad), got shape {q.shape}")
    return q


def forward_kinematics(q, frame: str = "tcp", model: PiperModel | None = None) -> np.ndarray:
    """``T_base_frame`` (4x4) for joint vector ``q`` [rad]; ``frame`` in {"flange", "tcp"}."""
    pm = model or default_model()
    fid = _frame_id(pm, frame)
    d = _data(pm)
    pin.forwardKinematics(pm.model, d, _as_q(q))
    return pin.updateFramePlacement(pm.model, d, fid).homogeneous


def frame_jacobian(q, frame: str = "tcp", model: PiperModel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(T_base_frame 4x4, 6x6 Jacobian in LOCAL_WORLD_ALIGNED: rows vx vy vz wx wy wz)."""
    pm = model or default_model()
    fid = _frame_id(pm, frame)
    d = _data(pm)
    q = _as_q(q)
    J = pin.computeFrameJacobian(pm.model, d, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    T = d.oMf[fid].homogeneous
    return T, J


def link_poses(q, model: PiperModel | None = None) -> list[np.ndarray]:
    """``T_base_link_i`` for links 1..6 (DH frames), for drawing and collision."""
    pm = model or default_model()
    d = _data(pm)
    pin.forwardKinematics(pm.model, d, _as_q(q))
    return [d.oMi[j].homogeneous for j in range(1, 7)]
