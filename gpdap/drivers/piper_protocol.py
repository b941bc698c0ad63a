"""PiPER CAN frames <-> typed values: pure encode/decode, no I/O, SI units in and out.

Every frame is classic CAN 2.0A, 11-bit ID, DLC 8, big-endian (``/work/shared/reference/piper-can.md``;
the vendor's ``piper-sdk`` V2 parser is the byte-level oracle, see ``tests/test_protocol_*.py``).
Units on the wire and here:

=========  ====================================  =====================================
wire       meaning                               here
=========  ====================================  =====================================
0.001 deg  joint angles, end-pose angles         rad
0.001 mm   end-pose position, gripper stroke     m
0.001 N*m  gripper effort                        N*m
0.001 A    motor current, bus current            A
0.1 V      driver voltage                        V
0.001 rad  motor speed [/s], motor position      rad/s, rad (the SDK's docstring says "rad")
0.1 deg    motor angle limits (0x473)            rad
0.01 rad   motor max acceleration [/s^2] (0x47C) rad/s^2 (the SDK's 0x475 setter; its 0x47C
           docstring says 0.001)
=========  ====================================  =====================================

Encoding rounds to the nearest wire unit and raises :class:`gpdap.errors.ConfigError` when a value
does not fit its field (nothing wraps). ``decode`` turns an arm->host frame into a feedback
dataclass (unknown IDs -> ``None``); ``decode_command`` does the same for host->arm frames (the
mock firmware's side).

``piper.dbc`` (next to this file, ``DBC_PATH``) describes the same 38 frames for standard CAN tools
(``candump can0 | python -m cantools decode gpdap/drivers/piper.dbc``); ``tests/test_protocol_dbc.py``
checks that both read and write the same bytes. The driver itself decodes with ``struct``.
"""
from __future__ import annotations

import copy
import math
import struct
from dataclasses import dataclass
from pathlib import Path

import can

from gpdap.errors import ConfigError

# --- IDs ----------------------------------------------------------------------------------------
ID_STATUS = 0x2A1
ID_END_POSE = (0x2A2, 0x2A3, 0x2A4)
ID_JOINTS = (0x2A5, 0x2A6, 0x2A7)
ID_GRIPPER = 0x2A8
ID_MOTOR_HIGH = tuple(range(0x251, 0x257))
ID_MOTOR_LOW = tuple(range(0x261, 0x267))
ID_MOTOR_LIMITS = 0x473
ID_MOTOR_MAX_ACC = 0x47C
ID_ACK = 0x476
ID_COLLISION_LEVELS = 0x47B
ID_FIRMWARE = 0x4AF

ID_MOTION_CTRL_1 = 0x150
ID_MOTION_CTRL_2 = 0x151
ID_CARTESIAN = (0x152, 0x153, 0x154)
ID_JOINT_CTRL = (0x155, 0x156, 0x157)
ID_GRIPPER_CTRL = 0x159
ID_MOTOR_ENABLE = 0x471
ID_LIMIT_QUERY = 0x472
ID_PARAM_QUERY = 0x477
ID_COLLISION_CONFIG = 0x47A

FEEDBACK_IDS = frozenset((ID_STATUS, *ID_END_POSE, *ID_JOINTS, ID_GRIPPER, *ID_MOTOR_HIGH, *ID_MOTOR_LOW,
                          ID_MOTOR_LIMITS, ID_MOTOR_MAX_ACC, ID_ACK, ID_COLLISION_LEVELS, ID_FIRMWARE))

# --- enumerations (values of 0x2A1 / 0x151) ------------------------------------------------------
CTRL_MODES = {0: "standby", 1: "CAN", 2: "teach", 3: "ethernet", 4: "wifi", 5: "remote", 6: "linkage-teach",
              7: "offline"}
MOVE_MODES = {0: "P", 1: "J", 2: "L", 3: "C", 4: "MIT", 5: "CPV"}
ARM_STATUS = {0: "normal", 1: "e-stop", 2: "no IK solution", 3: "singularity", 4: "target over limit",
              5: "joint communication error", 6: "brake not released", 7: "collision",
              8: "drag-teach overspeed", 9: "joint error", 0xA: "other", 0xB: "teach record",
              0xC: "teach execute", 0xD: "teach pause", 0xE: "NTC over-temperature", 0xF: "NTC over-temperature"}
MOTOR_STATUS_BITS = ("undervoltage", "motor overtemp", "overcurrent", "driver overtemp", "collision protection",
                     "driver error", "enabled", "stall")
ESTOP, RESUME = 0x01, 0x02  # 0x150 B0
CAN_MODE, MOVE_J = 0x01, 0x01
ENABLE, DISABLE = 0x02, 0x01  # 0x471 B1
ALL_MOTORS = 7

_MDEG = math.pi / 180_000.0  # rad per 0.001 deg
_DDEG = math.pi / 1800.0  # rad per 0.1 deg
_S_II, _S_STATUS = struct.Struct(">ii"), struct.Struct(">BBBBBBH")
_S_GRIP_FB, _S_GRIP_CMD = struct.Struct(">ihBx"), struct.Struct(">iHBB")
_S_HIGH, _S_LOW = struct.Struct(">hhi"), struct.Struct(">HhbBH")
_S_LIMITS, _S_ACC = struct.Struct(">BhhHx"), struct.Struct(">BH5x")
_S_BB, _S_6B, _S_3B = struct.Struct(">BB6x"), struct.Struct(">6B2x"), struct.Struct(">BBB5x")
_S_CTRL2, _S_PARAM = struct.Struct(">BBBBBB2x"), struct.Struct(">BBBBB3x")
_RANGES = {"b": (-128, 127), "B": (0, 255), "h": (-32768, 32767), "H": (0, 65535),
           "i": (-2**31, 2**31 - 1), "I": (0, 2**32 - 1)}


def _int(value: float, unit: float, kind: str, name: str, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` in SI as an integer count of ``unit``; raise if it does not fit the field."""
    try:
        n = round(value / unit)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"{name} must be a finite number, got {value!r}") from None
    flo, fhi = _RANGES[kind]
    lo = flo if lo is None else lo
    hi = fhi if hi is None else hi
    if not lo <= n <= hi:
        raise ConfigError(f"{name} = {value!r} is outside the field's range [{lo * unit:g}, {hi * unit:g}]")
    return n


class Frame(can.Message):
    """A ``can.Message`` with a cheap copy. python-can's ``virtual`` bus deep-copies every frame once
    per receiver; ``Message.__deepcopy__`` routes its ``bytearray`` through the generic ``copy``
    machinery (about half the cost of a virtual-bus send). This copy builds the same plain
    ``can.Message`` field by field with its own ``bytearray``: what arrives is unchanged."""

    __slots__ = ()

    def __deepcopy__(self, memo) -> can.Message:
        ch = self.channel
        return can.Message(timestamp=self.timestamp, arbitration_id=self.arbitration_id,
                           is_extended_id=self.is_extended_id, is_remote_frame=self.is_remote_frame,
                           is_error_frame=self.is_error_frame,
                           channel=ch if ch is None or isinstance(ch, (str, int)) else copy.deepcopy(ch, memo),
                           dlc=self.dlc, data=bytearray(self.data), is_fd=self.is_fd, is_rx=self.is_rx,
                           bitrate_switch=self.bitrate_switch, error_state_indicator=self.error_state_indicator)


def _msg(arbitration_id: int, data: bytes) -> can.Message:
    return Frame(arbitration_id=arbitration_id, data=data, is_extended_id=False, dlc=8)


# =================================================================================================
# Feedback (arm -> host)
# =================================================================================================
@dataclass(frozen=True, slots=True)
class ArmStatus:
    """0x2A1. ``err_code`` bits 8-13: J1-J6 over angle limit; bits 0-5: J1-J6 communication error."""

    ctrl_mode: int
    arm_status: int
    move_mode: int
    teach_status: int
    motion_status: int  # 0 = target reached
    trajectory_index: int
    err_code: int


@dataclass(frozen=True, slots=True)
class EndPosePart:
    """0x2A2/3/4 (part 0/1/2): (x, y) [m] / (z [m], rx [rad]) / (ry, rz) [rad]."""

    part: int
    first: float
    second: float


@dataclass(frozen=True, slots=True)
class JointFeedback:
    """0x2A5/6/7 (pair 0/1/2): joints 2*pair and 2*pair+1 (0-based) [rad]."""

    pair: int
    first: float
    second: float


@dataclass(frozen=True, slots=True)
class GripperFeedback:
    """0x2A8: opening [m], effort [N*m], status (bit6 enabled, bit7 homed, bits0-5 faults)."""

    width: float
    effort: float
    status: int

    @property
    def enabled(self) -> bool:
        return bool(self.status & 0x40)


@dataclass(frozen=True, slots=True)
class MotorHighSpeed:
    """0x251-0x256: motor 1..6 speed [rad/s], current [A], position [rad]."""

    motor: int
    speed: float
    current: float
    position: float


@dataclass(frozen=True, slots=True)
class MotorLowSpeed:
    """0x261-0x266: motor 1..6 voltage [V], temperatures [degC], status bits, bus current [A]."""

    motor: int
    voltage: float
    driver_temp: float
    motor_temp: float
    status: int
    bus_current: float

    @property
    def enabled(self) -> bool:
        return bool(self.status & 0x40)

    @property
    def faults(self) -> tuple[str, ...]:
        return tuple(n for b, n in enumerate(MOTOR_STATUS_BITS) if b != 6 and self.status >> b & 1)


@dataclass(frozen=True, slots=True)
class MotorLimits:
    """0x473: motor 1..6 angle limits [rad] and max speed [rad/s]."""

    motor: int
    max_angle: float
    min_angle: float
    max_speed: float


@dataclass(frozen=True, slots=True)
class MotorMaxAcc:
    """0x47C: motor 1..6 max acceleration [rad/s^2]."""

    motor: int
    max_acc: float


@dataclass(frozen=True, slots=True)
class SetAck:
    """0x476: acknowledgement; ``command`` = low byte of the acknowledged command's ID."""

    command: int
    zero_ok: int


@dataclass(frozen=True, slots=True)
class CollisionLevels:
    """0x47B: collision protection level J1..J6 (0 off .. 8)."""

    levels: tuple[int, int, int, int, int, int]


@dataclass(frozen=True, slots=True)
class FirmwareChunk:
    """0x4AF: 8 bytes of the multi-frame firmware ASCII (the version follows ``S-V``)."""

    data: bytes


def _d_status(i, d):
    return ArmStatus(*_S_STATUS.unpack_from(d))


def _d_end_pose(i, d):
    a, b = _S_II.unpack_from(d)
    part = i - 0x2A2
    return EndPosePart(part, a * (1e-6 if part < 2 else _MDEG), b * (1e-6 if part == 0 else _MDEG))


def _d_joints(i, d):
    a, b = _S_II.unpack_from(d)
    return JointFeedback(i - 0x2A5, a * _MDEG, b * _MDEG)


def _d_gripper(i, d):
    w, e, s = _S_GRIP_FB.unpack_from(d)
    return GripperFeedback(w * 1e-6, e * 1e-3, s)


def _d_high(i, d):
    v, c, p = _S_HIGH.unpack_from(d)
    return MotorHighSpeed(i - 0x250, v * 1e-3, c * 1e-3, p * 1e-3)


def _d_low(i, d):
    v, t, mt, s, c = _S_LOW.unpack_from(d)
    return MotorLowSpeed(i - 0x260, v * 0.1, float(t), float(mt), s, c * 1e-3)


def _d_limits(i, d):
    m, hi, lo, v = _S_LIMITS.unpack_from(d)
    return MotorLimits(m, hi * _DDEG, lo * _DDEG, v * 1e-3)


_DECODERS = {ID_STATUS: _d_status, ID_GRIPPER: _d_gripper, ID_MOTOR_LIMITS: _d_limits,
             ID_MOTOR_MAX_ACC: lambda i, d: MotorMaxAcc(d[0], _S_ACC.unpack_from(d)[1] * 0.01),
             ID_ACK: lambda i, d: SetAck(d[0], d[1]),
             ID_COLLISION_LEVELS: lambda i, d: CollisionLevels(tuple(d[:6])),
             ID_FIRMWARE: lambda i, d: FirmwareChunk(bytes(d[:8]))}
_DECODERS.update({i: _d_end_pose for i in ID_END_POSE})
_DECODERS.update({i: _d_joints for i in ID_JOINTS})
_DECODERS.update({i: _d_high for i in ID_MOTOR_HIGH})
_DECODERS.update({i: _d_low for i in ID_MOTOR_LOW})


def decode(msg: can.Message):
    """An arm->host frame as its feedback dataclass; ``None`` for IDs this protocol does not know,
    extended IDs, error/remote frames and frames shorter than 8 bytes."""
    f = _DECODERS.get(msg.arbitration_id)
    if f is None or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame or len(msg.data) < 8:
        return None
    return f(msg.arbitration_id, msg.data)


# --- feedback encoders (the mock firmware's side) ------------------------------------------------
def encode_status(s: ArmStatus) -> can.Message:
    vals = (s.ctrl_mode, s.arm_status, s.move_mode, s.teach_status, s.motion_status, s.trajectory_index)
    for name, v in zip(("ctrl_mode", "arm_status", "move_mode", "teach_status", "motion_status",
                        "trajectory_index"), vals):
        _int(v, 1, "B", name)
    return _msg(ID_STATUS, _S_STATUS.pack(*vals, _int(s.err_code, 1, "H", "err_code")))


def encode_joint_feedback(q) -> list[can.Message]:
    """Joint angles (6,) [rad] -> the three 0x2A5-0x2A7 frames."""
    n = [_int(float(q[j]), _MDEG, "i", f"J{j + 1}") for j in range(6)]
    return [_msg(ID_JOINTS[k], _S_II.pack(n[2 * k], n[2 * k + 1])) for k in range(3)]


_POSE_NAMES = ("x", "y", "z", "rx", "ry", "rz")


def encode_end_pose(pose) -> list[can.Message]:
    """(x, y, z [m], rx, ry, rz [rad]) -> the three 0x2A2-0x2A4 frames."""
    units = (1e-6, 1e-6, 1e-6, _MDEG, _MDEG, _MDEG)
    n = [_int(float(pose[k]), units[k], "i", _POSE_NAMES[k]) for k in range(6)]
    return [_msg(ID_END_POSE[k], _S_II.pack(n[2 * k], n[2 * k + 1])) for k in range(3)]


def encode_gripper_feedback(width: float, effort: float, status: int) -> can.Message:
    return _msg(ID_GRIPPER, _S_GRIP_FB.pack(_int(width, 1e-6, "i", "gripper width"),
                                            _int(effort, 1e-3, "h", "gripper effort"), _int(status, 1, "B", "status")))


def encode_motor_high(motor: int, speed: float, current: float, position: float) -> can.Message:
    _int(motor, 1, "B", "motor", 1, 6)
    return _msg(0x250 + motor, _S_HIGH.pack(_int(speed, 1e-3, "h", "motor speed"), _int(current, 1e-3, "h", "current"),
                                            _int(position, 1e-3, "i", "motor position")))


def encode_motor_low(motor: int, voltage: float, driver_temp: float, motor_temp: float, status: int,
                     bus_current: float) -> can.Message:
    _int(motor, 1, "B", "motor", 1, 6)
    return _msg(0x260 + motor, _S_LOW.pack(_int(voltage, 0.1, "H", "voltage"), _int(driver_temp, 1, "h", "driver temp"),
                                           _int(motor_temp, 1, "b", "motor temp"), _int(status, 1, "B", "status"),
                                           _int(bus_current, 1e-3, "H", "bus current")))


def encode_motor_limits(motor: int, max_angle: float, min_angle: float, max_speed: float) -> can.Message:
    return _msg(ID_MOTOR_LIMITS, _S_LIMITS.pack(_int(motor, 1, "B", "motor", 1, 6), _int(max_angle, _DDEG, "h", "max angle"),
                                                _int(min_angle, _DDEG, "h", "min angle"), _int(max_speed, 1e-3, "H", "max speed")))


def encode_motor_max_acc(motor: int, max_acc: float) -> can.Message:
    return _msg(ID_MOTOR_MAX_ACC, _S_ACC.pack(_int(motor, 1, "B", "motor", 1, 6), _int(max_acc, 0.01, "H", "max acc")))


def encode_ack(command_id: int, zero_ok: int = 0) -> can.Message:
    return _msg(ID_ACK, _S_BB.pack(command_id & 0xFF, _int(zero_ok, 1, "B", "zero_ok")))


def encode_collision_levels(levels) -> can.Message:
    return _msg(ID_COLLISION_LEVELS, _S_6B.pack(*(_int(v, 1, "B", f"J{j + 1} level", 0, 8) for j, v in enumerate(levels))))


def encode_firmware(text: str) -> list[can.Message]:
    """The firmware ASCII as 0x4AF frames of 8 bytes (zero padded)."""
    raw = text.encode("ascii")
    raw += b"\0" * (-len(raw) % 8)
    return [_msg(ID_FIRMWARE, raw[k:k + 8]) for k in range(0, len(raw), 8)]


def firmware_version(data: bytes) -> str | None:
    """The ``S-V...`` version string (8 characters, as the SDK reads it) in collected 0x4AF bytes."""
    k = data.find(b"S-V")
    return None if k < 0 else data[k:k + 8].decode("ascii", errors="ignore").rstrip("\0")




# =================================================================================================
# Commands (host -> arm)
# =================================================================================================
@dataclass(frozen=True, slots=True)
class MotionCtrl1:
    """0x150: e-stop (1 stop, damped; 2 resume: power cut, the arm drops), trajectory ctrl, drag-teach."""

    estop: int = 0
    track_ctrl: int = 0
    drag_teach: int = 0


@dataclass(frozen=True, slots=True)
class MotionCtrl2:
    """0x151: control mode (1 = CAN), move mode (0 P, 1 J, 2 L, 3 C, 4 MIT), speed [%], MIT flag, dwell, mount."""

    ctrl_mode: int = CAN_MODE
    move_mode: int = MOVE_J
    speed_percent: int = 100
    mit_mode: int = 0
    dwell: int = 0
    mount: int = 0


@dataclass(frozen=True, slots=True)
class CartesianTarget:
    """0x152/3/4 (part 0/1/2), same layout as :class:`EndPosePart`."""

    part: int
    first: float
    second: float


@dataclass(frozen=True, slots=True)
class JointTarget:
    """0x155/6/7 (pair 0/1/2): targets of joints 2*pair, 2*pair+1 [rad]."""

    pair: int
    first: float
    second: float


@dataclass(frozen=True, slots=True)
class GripperCommand:
    """0x159: opening [m], effort [N*m], code (0 disable, 1 enable, 2 disable+clear, 3 enable+clear), 0xAE = set zero."""

    width: float
    effort: float
    code: int
    set_zero: int = 0

    @property
    def enable(self) -> bool:
        return bool(self.code & 1)


@dataclass(frozen=True, slots=True)
class MotorEnable:
    """0x471: motor 1..6 or 7/0xFF (all); ``enable`` True = 0x02, False = 0x01."""

    motor: int
    enable: bool


@dataclass(frozen=True, slots=True)
class LimitQuery:
    """0x472: motor 1..6; content 1 = angle limits + max speed (-> 0x473), 2 = max acceleration (-> 0x47C)."""

    motor: int
    content: int


@dataclass(frozen=True, slots=True)
class ParamQuery:
    """0x477: B0 query (1 end vel/acc -> 0x478, 2 collision levels -> 0x47B, ...), B1 setting, ..."""

    query: int
    setting: int = 0
    feedback_0x48x: int = 0
    load_valid: int = 0
    load: int = 3


@dataclass(frozen=True, slots=True)
class CollisionConfig:
    """0x47A: collision protection level J1..J6, 0 (off) .. 8."""

    levels: tuple[int, int, int, int, int, int]


@dataclass(frozen=True, slots=True)
class FirmwareQuery:
    """0x4AF ``[01 00 ...]``: ask for the firmware version."""


def encode_joint_command(q) -> list[can.Message]:
    """Joint targets (6,) [rad] -> the three 0x155-0x157 frames (0.001 deg, int32)."""
    if len(q) != 6:
        raise ConfigError(f"a joint command has 6 angles (J1..J6) [rad], got {len(q)}")
    n = [_int(float(q[j]), _MDEG, "i", f"J{j + 1} target") for j in range(6)]
    return [_msg(ID_JOINT_CTRL[k], _S_II.pack(n[2 * k], n[2 * k + 1])) for k in range(3)]


def encode_gripper_command(width_m: float, effort_nm: float, enable: bool = True, *, clear_error: bool = False,
                           set_zero: bool = False) -> can.Message:
    """0x159: opening [m] (int32 0.001 mm), effort [N*m] 0..5 (u16 0.001 N*m), enable / clear-error code."""
    code = (1 if enable else 0) | (2 if clear_error else 0)
    return _msg(ID_GRIPPER_CTRL, _S_GRIP_CMD.pack(_int(width_m, 1e-6, "i", "gripper width"),
                                                  _int(effort_nm, 1e-3, "H", "gripper effort", 0, 5000), code,
                                                  0xAE if set_zero else 0))


def encode_motion_ctrl_1(estop: int = 0, track_ctrl: int = 0, drag_teach: int = 0) -> can.Message:
    return _msg(ID_MOTION_CTRL_1, _S_3B.pack(_int(estop, 1, "B", "estop", 0, 2), _int(track_ctrl, 1, "B", "track_ctrl", 0, 8),
                                             _int(drag_teach, 1, "B", "drag_teach", 0, 7)))


def encode_estop() -> can.Message:
    """0x150 [01 ..]: the firmware's damped stop (the arm lowers slowly)."""
    return encode_motion_ctrl_1(ESTOP)


def encode_resume() -> can.Message:
    """0x150 [02 ..]: reset -- the motors lose power and the arm DROPS; errors are cleared."""
    return encode_motion_ctrl_1(RESUME)


def encode_mode(ctrl_mode: int = CAN_MODE, move_mode: int = MOVE_J, speed_percent: int = 100, mit_mode: int = 0,
                dwell: int = 0, mount: int = 0) -> can.Message:
    """0x151: the mode frame; the default is CAN command mode, MOVE J, 100 % speed, position-velocity."""
    if mit_mode not in (0x00, 0xAD, 0xFF):
        raise ConfigError(f"mit_mode must be one of 0x00 (position-velocity), 0xAD (MIT), 0xFF; got {mit_mode:#x}")
    return _msg(ID_MOTION_CTRL_2, _S_CTRL2.pack(_int(ctrl_mode, 1, "B", "ctrl_mode", 0, 7), _int(move_mode, 1, "B", "move_mode", 0, 5),
                                                _int(speed_percent, 1, "B", "speed_percent", 0, 100), mit_mode,
                                                _int(dwell, 1, "B", "dwell"), _int(mount, 1, "B", "mount", 0, 3)))


def encode_cartesian_target(pose) -> list[can.Message]:
    """(x, y, z [m], rx, ry, rz [rad]) -> the three 0x152-0x154 frames."""
    return [_msg(ID_CARTESIAN[k], m.data) for k, m in enumerate(encode_end_pose(pose))]


def encode_motor_enable(motor: int = ALL_MOTORS, enable: bool = True) -> can.Message:
    if motor not in (1, 2, 3, 4, 5, 6, 7, 0xFF):
        raise ConfigError(f"motor must be 1..6, 7 or 0xFF (all), got {motor!r}")
    return _msg(ID_MOTOR_ENABLE, _S_BB.pack(motor, ENABLE if enable else DISABLE))


def encode_limit_query(motor: int, content: int = 1) -> can.Message:
    if motor not in range(1, 7) or content not in (1, 2):
        raise ConfigError(f"limit query needs motor 1..6 and content 1 (angle/speed) or 2 (acceleration), got {motor}, {content}")
    return _msg(ID_LIMIT_QUERY, _S_BB.pack(motor, content))


def encode_param_query(query: int, setting: int = 0, feedback_0x48x: int = 0, load_valid: int = 0, load: int = 3) -> can.Message:
    return _msg(ID_PARAM_QUERY, _S_PARAM.pack(_int(query, 1, "B", "query", 0, 4), _int(setting, 1, "B", "setting", 0, 2),
                                              _int(feedback_0x48x, 1, "B", "feedback_0x48x", 0, 2),
                                              _int(load_valid, 1, "B", "load_valid"), _int(load, 1, "B", "load", 0, 3)))


def encode_collision_config(levels) -> can.Message:
    if len(levels) != 6:
        raise ConfigError(f"collision protection needs 6 levels (J1..J6, 0..8), got {len(levels)}")
    return _msg(ID_COLLISION_CONFIG, _S_6B.pack(*(_int(v, 1, "B", f"J{j + 1} level", 0, 8) for j, v in enumerate(levels))))


def encode_firmware_query() -> can.Message:
    return _msg(ID_FIRMWARE, bytes([0x01, 0, 0, 0, 0, 0, 0, 0]))


def _c_cart(i, d):
    a, b = _S_II.unpack_from(d)
    part = i - 0x152
    return CartesianTarget(part, a * (1e-6 if part < 2 else _MDEG), b * (1e-6 if part == 0 else _MDEG))


def _c_joint(i, d):
    a, b = _S_II.unpack_from(d)
    return JointTarget(i - 0x155, a * _MDEG, b * _MDEG)


def _c_gripper(i, d):
    w, e, c, z = _S_GRIP_CMD.unpack_from(d)
    return GripperCommand(w * 1e-6, e * 1e-3, c, z)


_CMD_DECODERS = {
    ID_MOTION_CTRL_1: lambda i, d: MotionCtrl1(*_S_3B.unpack_from(d)),
    ID_MOTION_CTRL_2: lambda i, d: MotionCtrl2(*_S_CTRL2.unpack_from(d)),
    ID_GRIPPER_CTRL: _c_gripper,
    ID_MOTOR_ENABLE: lambda i, d: MotorEnable(d[0], d[1] == ENABLE),
    ID_LIMIT_QUERY: lambda i, d: LimitQuery(d[0], d[1]),
    ID_PARAM_QUERY: lambda i, d: ParamQuery(*_S_PARAM.unpack_from(d)),
    ID_COLLISION_CONFIG: lambda i, d: CollisionConfig(tuple(d[:6])),
    ID_FIRMWARE: lambda i, d: FirmwareQuery() if d[0] == 0x01 else None,
}
_CMD_DECODERS.update({i: _c_cart for i in ID_CARTESIAN})
_CMD_DECODERS.update({i: _c_joint for i in ID_JOINT_CTRL})


def decode_command(msg: can.Message):
    """A host->arm frame as its command dataclass; ``None`` for IDs this protocol does not know."""
    f = _CMD_DECODERS.get(msg.arbitration_id)
    if f is None or msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame or len(msg.data) < 8:
        return None
    return f(msg.arbitration_id, msg.data)


# The same frames as a DBC database, for standard CAN tools (cantools, SavvyCAN, candump | cantools decode).
DBC_PATH = Path(__file__).with_name("piper.dbc")
