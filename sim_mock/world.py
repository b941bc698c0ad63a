"""The MuJoCo scene of the mock: the PiPER (from ``gpdap.kinematics``' MJCF export), a table and boxes.

Frames: the robot base sits on the table top, which is the plane z = 0 of the base frame.
The wrist camera is mounted on the flange at ``T_flange_cam`` (OpenCV optical frame).

Stable API used by ``sim_mock.firmware`` and the camera (keep it when extending the scene)::

    World(boxes=(), T_flange_cam=DEFAULT_T_FLANGE_CAM, timestep=0.002)
    .model, .data                       raw MuJoCo handles
    .arm_qpos() / .arm_qvel()           (6,) [rad], [rad/s]
    .set_arm_ctrl(q)                    position-servo targets (6,) [rad]
    .gripper_width() / .set_gripper_ctrl(width)   opening [m], 0..0.07
    .reset(q, gripper_width=0.07)       teleport the arm, zero velocities
    .step(n=1)                          advance n physics steps; .time [s], .timestep [s]
"""
from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from dataclasses import dataclass  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from gpdap.kinematics.export import mjcf_document, mjcf_parts  # noqa: E402
from gpdap.kinematics.model import GRIPPER_STROKE, HOME_Q, JOINT_NAMES, TCP_OFFSET  # noqa: E402


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _default_T_flange_cam() -> np.ndarray:
    """The mock's true camera mount: above the gripper (flange -x), looking along the approach
    axis, image 'down' towards the fingers."""
    T = np.eye(4)
    T[:3, :3] = _rot_z(-np.pi / 2)
    T[:3, 3] = [-0.065, 0.0, 0.055]
    return T


DEFAULT_T_FLANGE_CAM = _default_T_flange_cam()


@dataclass(frozen=True)
class BoxSpec:
    """A box on the table: centre [m] in base, full size [m], yaw [rad] about z."""

    name: str
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0
    rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.6, 1.0)
    mass: float = 0.1


def _box_xml(b: BoxSpec) -> str:
    c = " ".join(f"{v:.6g}" for v in b.center)
    h = " ".join(f"{v / 2:.6g}" for v in b.size)
    rgba = " ".join(f"{v:.3g}" for v in b.rgba)
    return (f'<body name="{b.name}" pos="{c}" euler="0 0 {b.yaw:.6g}"><freejoint name="{b.name}_free"/>'
            f'<geom name="{b.name}" type="box" size="{h}" rgba="{rgba}" mass="{b.mass:.6g}" '
            f'friction="1.0 0.02 0.001" condim="4"/></body>')


class World:
    """The MuJoCo model and data of one mock scene."""

    def __init__(self, boxes=(), T_flange_cam: np.ndarray | None = None, timestep: float = 0.002,
                 tcp_offset: float = TCP_OFFSET):
        self.boxes = tuple(boxes)
        self.T_flange_cam = np.array(DEFAULT_T_FLANGE_CAM if T_flange_cam is None else T_flange_cam, dtype=float)
        table = ('<geom name="table" type="box" pos="0.3 0 -0.02" size="0.6 0.6 0.02" rgba="0.55 0.45 0.35 1" '
                 'friction="1.0 0.02 0.001"/>')
        light = '<light name="top" pos="0.3 0 1.5" dir="0 0 -1" directional="true" castshadow="false"/>'
        self.xml = mjcf_document(mjcf_parts(tcp_offset), extra_worldbody=light + table + "".join(_box_xml(b) for b in self.boxes),
                                 timestep=timestep, model_name="gpdap_mock")
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._qadr = np.array([m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in JOINT_NAMES])
        self._dadr = np.array([m.jnt_dofadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in JOINT_NAMES])
        self._finger_qadr = [m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)]
                             for n in ("finger_left", "finger_right")]
        self._act = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in JOINT_NAMES])
        self._act_gripper = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, "gripper")
        self.reset(HOME_Q)

    # --- state -----------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    def arm_qpos(self) -> np.ndarray:
        return self.data.qpos[self._qadr].copy()

    def arm_qvel(self) -> np.ndarray:
        return self.data.qvel[self._dadr].copy()

    def gripper_width(self) -> float:
        return float(self.data.qpos[self._finger_qadr[0]] + self.data.qpos[self._finger_qadr[1]])

    # --- commands --------------------------------------------------------------------------
    def set_arm_ctrl(self, q) -> None:
        self.data.ctrl[self._act] = np.asarray(q, dtype=float)

    def set_gripper_ctrl(self, width: float) -> None:
        self.data.ctrl[self._act_gripper] = 0.5 * float(np.clip(width, 0.0, GRIPPER_STROKE))

    def reset(self, q, gripper_width: float = GRIPPER_STROKE) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = np.asarray(q, dtype=float)
        for a in self._finger_qadr:
            self.data.qpos[a] = 0.5 * gripper_width
        self.set_arm_ctrl(q)
        self.set_gripper_ctrl(gripper_width)
        mujoco.mj_forward(self.model, self.data)

    def step(self, n: int = 1) -> None:
        mujoco.mj_step(self.model, self.data, nstep=int(n))
