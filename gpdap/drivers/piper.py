"""PiperArm: the AgileX PiPER on python-can -- receive side, state, commands, watchdog.

::

    with PiperArm("can0") as arm:            # socketcan; also "slcan", "virtual", any python-can interface
        arm.enable()                         # all motors + gripper, confirmed from the enable bits
        arm.move_to(READY_Q)                 # ruckig plan -> safety gate -> 200 Hz MOVE J stream
        res = arm.stream(trajectory)         # StreamResult: what was sent (after the gate) and the feedback
    # leaving the block always sends the firmware's damped stop (0x150 01)

Every joint target goes through ``gpdap.kinematics.safety.SafetyGate`` (the whole trajectory before
the first frame, then each sample against the previous one as it is sent). While streaming, the
watchdog stops at once -- no further joint frame, then the damped e-stop -- and raises a typed error
when joint feedback is older than ``watchdog`` (50 ms), the arm reports a non-normal status or an
error bit, a motor loses its enable bit, or the bus goes off. Ctrl-C does the same and re-raises
KeyboardInterrupt. A target the gate refuses mid-stream stops streaming (the arm holds the last
target; no e-stop, the arm is healthy) and re-raises the SafetyError. Errors that stop a stream
carry the partial :class:`StreamResult` as ``err.result``.

Timing (real clock): the stream keeps a fixed 5 ms grid (``CycleTimer``) anchored half a period
after the newest joint feedback (``PiperConfig.stream_phase``), so its slots fall between the arm's
feedback bursts, while the receive thread is idle, instead of wherever ``stream()`` was called.
``PiperConfig(rt_priority=P)`` (opt-in, needs CAP_SYS_NICE) runs the stream thread at SCHED_FIFO
``P`` during ``stream()`` and the receive thread at ``P - 1`` (``gpdap.drivers.realtime``): on a
loaded machine that is what keeps p99 period jitter under 1 ms (README, CAN figures).

Clock: waits go through a ``gpdap.drivers.clock.Clock``. With a real clock a receive thread keeps
the state current; with the mock's ``SimClock`` (``PiperArm(..., clock=mock.clock)``) there is no
thread: each wait advances simulated time (the mock runs its firmware cycles) and the driver then
reads every frame waiting on its bus -- the same frames, decoded by the same code.
"""
from __future__ import annotations

import logging
import math
import threading
import time
import warnings
from collections import deque
from dataclasses import dataclass

import can
import numpy as np

from gpdap.drivers import piper_protocol as pp
from gpdap.drivers.can_link import PIPER_BITRATE, can_interfaces, link_info
from gpdap.drivers.clock import Clock, RealClock
from gpdap.drivers.cycle_timer import CycleStats, CycleTimer
from gpdap.drivers.piper_state import ArmState, FeedbackCache
from gpdap.drivers.realtime import check_priority, restore, set_fifo
from gpdap.errors import (ConfigError, DriverError, DriverInitError, DriverOperationError, DriverTimeoutError,
                          SafetyError)
from gpdap.kinematics.safety import SafetyGate

log = logging.getLogger(__name__)
INTERFACES = ("socketcan", "slcan", "virtual")  # tested; any other python-can interface name is passed through
CAN_ERR_BUSOFF = 0x040
JOINT_FB_FIRST = pp.ID_JOINTS[0]
FEEDBACK_PERIOD = 0.005  # [s] the firmware's joint/status feedback period (200 Hz)


@dataclass(frozen=True, kw_only=True)
class PiperConfig:
    """Driver settings that rarely change."""

    watchdog: float = 0.05  # [s] max age of joint feedback while streaming
    enable_timeout: float = 1.0  # [s] for all six enable bits (0x471 resent every enable_retry)
    enable_retry: float = 0.05  # [s]
    speed_percent: int = 100  # 0x151 B2 while streaming; the planner's limits are what slow motions down
    gripper_effort: float = 1.0  # [N*m] default gripper effort, 0..5
    firmware_timeout: float = 0.2  # [s] wait for the 0x4AF answer at connect (not an error when missing)
    # Real clock only: where the command slots fall in the arm's 5 ms feedback cycle, as a fraction
    # of that cycle after the joint feedback bursts (0.5 = midway between two bursts, when the
    # receive thread is idle and the stream thread does not wait for the interpreter lock behind
    # it). None: the first slot is "now". Costs at most 5 ms before the first target.
    stream_phase: float | None = 0.5
    # SCHED_FIFO priority (1..99) for the stream thread while stream() runs and for the receive
    # thread (one below); None = normal scheduling. Opt-in: needs CAP_SYS_NICE or an rtprio limit; a
    # refusal logs one warning and streaming goes on at normal priority (gpdap.drivers.realtime).
    rt_priority: int | None = None
    # [rad] A stream's first target is stepped (gate rule ``max_step``) from the last target sent in
    # this enabled session while the measured joints lie within this of it (the arm is still
    # settling on it, or a grasped object pushed it back a little: it holds that target anyway);
    # otherwise, or after stop()/disable()/enable()/a refused stream, from the measured joints.
    resume_tolerance: float = float(np.deg2rad(3.0))

    def __post_init__(self):
        if not 0 <= self.resume_tolerance <= np.deg2rad(10.0):
            raise ConfigError(f"resume_tolerance must be in [0, 10 deg] (in rad), got {self.resume_tolerance}")
        for name in ("watchdog", "enable_timeout", "enable_retry", "firmware_timeout"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0 s, got {getattr(self, name)}")
        if not 0 < self.speed_percent <= 100:
            raise ConfigError(f"speed_percent must be in 1..100, got {self.speed_percent}")
        if not 0 <= self.gripper_effort <= 5:
            raise ConfigError(f"gripper_effort must be in 0..5 N*m, got {self.gripper_effort}")
        if self.stream_phase is not None and not 0 <= self.stream_phase < 1:
            raise ConfigError(f"stream_phase must be in [0, 1) (a fraction of the 5 ms feedback cycle) or None, "
                              f"got {self.stream_phase}")
        check_priority(self.rt_priority)


@dataclass(frozen=True, kw_only=True)
class StreamResult:
    """One stream: row k is cycle k. ``q_cmd`` is what was SENT (after the safety gate)."""

    t: np.ndarray  # (N,) [s] send time of each target (driver clock)
    q_cmd: np.ndarray  # (N, 6) [rad]
    q_fb: np.ndarray  # (N, 6) [rad] latest joint feedback when target k was sent
    t_fb: np.ndarray  # (N,) [s] arrival of that feedback (oldest of its three frames)
    gripper_cmd: np.ndarray | None  # (N,) [m] gripper width sent per cycle (nan = none that cycle)
    stats: CycleStats
    completed: bool
    error: str | None = None

    @property
    def n_sent(self) -> int:
        return len(self.t)


class _PumpedClock(Clock):
    """A simulated clock whose waits end by reading the driver's bus (no receive thread)."""

    simulated = True

    def __init__(self, clock: Clock, pump):
        self._clock, self._pump = clock, pump

    def now(self) -> float:
        return self._clock.now()

    def sleep_until(self, t: float) -> None:
        self._clock.sleep_until(t)
        self._pump()


def _as_samples(trajectory) -> tuple[np.ndarray, float]:
    Q = getattr(trajectory, "q", trajectory)
    dt = float(getattr(trajectory, "dt", 0.005))
    Q = np.asarray(Q, dtype=float)
    if Q.ndim != 2 or Q.shape[1] != 6 or len(Q) == 0:
        raise ConfigError(f"a trajectory is a JointTrajectory or an (N, 6) array of joint targets [rad], got shape {Q.shape}")
    if not 0.001 <= dt <= 0.1:
        raise ConfigError(f"trajectory dt must be in [0.001, 0.1] s, got {dt}")
    return Q, dt


class PiperArm:
    """One PiPER on one CAN channel."""

    def __init__(self, channel: str = "can0", interface: str = "socketcan", *, bitrate: int = PIPER_BITRATE,
                 safety: SafetyGate | None = None, connect_timeout: float = 1.0, clock: Clock | None = None,
                 config: PiperConfig | None = None):
        if not isinstance(interface, str) or not interface:
            raise ConfigError(f"interface must be a python-can interface name such as {', '.join(INTERFACES)}")
        if not connect_timeout > 0:
            raise ConfigError(f"connect_timeout must be > 0 s, got {connect_timeout}")
        self.channel, self.interface, self.bitrate = channel, interface, int(bitrate)
        self.safety = safety if safety is not None else SafetyGate()
        self.connect_timeout = float(connect_timeout)
        self.config = config or PiperConfig()
        base = clock or RealClock()
        self.clock: Clock = _PumpedClock(base, self._drain) if base.simulated else base
        self._bus: can.BusABC | None = None
        self._rx_thread: threading.Thread | None = None
        self._rx_stop = threading.Event()
        self._rx_error: Exception | None = None
        self._cache = FeedbackCache()
        self._bus_off = False
        self._joint_stamps: deque = deque(maxlen=20)  # interface stamps of the last 0x2A5 frames (100 ms)
        self._last_sent: np.ndarray | None = None  # the last joint target sent by stream() since enable()
        self.error_frames = 0

    # --- lifecycle ---------------------------------------------------------------------------------
    @property
    def is_connected(self) -> bool:
        return self._bus is not None

    def connect(self) -> "PiperArm":
        """Open the bus, wait for joint feedback, read the firmware version; raise naming the cause."""
        if self._bus is not None:
            return self
        self._check_link()
        kw = {"bitrate": self.bitrate} if self.interface not in ("socketcan", "virtual") else {}
        try:
            self._bus = can.Bus(channel=self.channel, interface=self.interface, **kw)
        except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as e:
            raise DriverInitError(f"cannot open the {self.interface} bus on {self.channel!r}: {e} "
                                  f"(interfaces gpdap tests: {', '.join(INTERFACES)})") from e
        self._cache = FeedbackCache()
        self._bus_off, self._rx_error = False, None
        if not self.clock.simulated:
            self._rx_stop.clear()
            self._rx_thread = threading.Thread(target=self._rx_loop, name=f"PiperArm rx {self.channel}", daemon=True)
            self._rx_thread.start()
        try:
            self._await_feedback()
            self._send([pp.encode_firmware_query()])
            self._wait_for(lambda: self._cache.firmware.find(b"S-V") >= 0, self.config.firmware_timeout)
        except BaseException:
            self.disconnect()
            raise
        return self

    def disconnect(self) -> None:
        if self._bus is None:
            return
        self._rx_stop.set()
        if self._rx_thread is not None:
            self._rx_thread.join(timeout=0.5)
            self._rx_thread = None
        try:
            self._bus.shutdown()
        finally:
            self._bus = None

    def __enter__(self) -> "PiperArm":
        return self.connect()

    def __exit__(self, *exc) -> None:
        try:
            if self._bus is not None:
                self.stop()
        except DriverError as e:
            log.warning("could not send the stop on exit: %s", e)
        finally:
            self.disconnect()

    def _check_link(self) -> None:
        if self.interface != "socketcan":
            return
        info = link_info(self.channel)
        if not info.exists:
            present = ", ".join(can_interfaces()) or "none"
            raise DriverInitError(f"CAN interface {self.channel!r} not found (CAN interfaces present: {present}): plug in the "
                                  f"USB-CAN adapter or pass the right channel")
        if not info.up:
            raise DriverInitError(f"CAN interface {self.channel!r} is down: {info.bring_up_hint(self.bitrate)}")
        if info.bitrate is not None and info.bitrate != self.bitrate:
            raise DriverInitError(f"CAN interface {self.channel!r} runs at {info.bitrate} bit/s, the PiPER needs "
                                  f"{self.bitrate}: {info.bring_up_hint(self.bitrate)}")
        if info.state == "BUS-OFF":
            raise DriverInitError(f"CAN interface {self.channel!r} is BUS-OFF (no ACK: arm off, wrong bitrate or wiring): "
                                  f"{info.bring_up_hint(self.bitrate)}")

    def _await_feedback(self) -> None:
        ok = self._wait_for(lambda: not np.isnan(self._cache.joint_age_ref()), self.connect_timeout)
        if ok:
            return
        n = sum(self._cache.counts.values())
        if self._bus_off or self.error_frames:
            raise DriverInitError(f"{self.channel}: the CAN controller reports errors (bus-off/no ACK) -- wrong bitrate "
                                  f"(the PiPER needs {self.bitrate} bit/s), arm off, or wiring/termination")
        if n == 0:
            raise DriverTimeoutError(f"no CAN frames on {self.channel} within {self.connect_timeout:g} s: is the arm powered "
                                     f"and its CAN cable on this adapter? (a wrong bitrate looks the same)")
        ids = ", ".join(f"0x{i:03X}" for i in sorted(self._cache.counts)[:8])
        commands = set(self._cache.counts) & set(pp.ID_JOINT_CTRL)
        who = ("another node is sending joint COMMANDS (0x155-0x157): a leader / teach-input arm (0x470 0xFA) or a "
               "second controller" if commands else "the arm is probably set up as a leader / teach-input arm (0x470 0xFA) "
               "or its feedback IDs are offset")
        raise DriverInitError(f"{n} CAN frames on {self.channel} (IDs {ids}) but no joint feedback (0x2A5-0x2A7) within "
                              f"{self.connect_timeout:g} s: {who}; set the arm to follower (0x470 0xFC) and power-cycle it")

    # --- receive side --------------------------------------------------------------------------------
    def _on_frame(self, m: can.Message, t: float | None = None) -> None:
        if m.is_error_frame:
            self.error_frames += 1
            if m.arbitration_id & CAN_ERR_BUSOFF:
                self._bus_off = True
            return
        if m.arbitration_id == JOINT_FB_FIRST:
            self._joint_stamps.append(m.timestamp)  # the interface's own stamp (for the stream's phase)
        self._cache.update(pp.decode(m), m.arbitration_id, self.clock.now() if t is None else t)

    def _drain(self) -> None:
        """Read every frame waiting on the bus (simulated clock: time stands still while draining, so
        every frame of the batch gets the same arrival time)."""
        bus = self._bus
        if bus is None:
            return
        t = self.clock.now()
        on_frame = self._on_frame
        while (m := bus.recv(timeout=0.0)) is not None:
            on_frame(m, t)

    def _rx_loop(self) -> None:
        p = self.config.rt_priority
        set_fifo(None if p is None else max(1, p - 1), what="PiperArm receive thread")  # ends with the thread
        while not self._rx_stop.is_set():
            try:
                m = self._bus.recv(timeout=0.05)
            except (can.CanError, OSError, AttributeError) as e:
                if not self._rx_stop.is_set():
                    self._rx_error = e
                return
            if m is not None:
                self._on_frame(m)

    def _wait_for(self, cond, timeout: float, step: float = 0.005) -> bool:
        t_end = self.clock.now() + timeout
        while not cond():
            if self.clock.now() >= t_end:
                return False
            self.clock.sleep(step)
        return True

    def wait(self, seconds: float) -> ArmState:
        """Let ``seconds`` pass on the driver's clock (simulated time advances the mock); returns the state."""
        self.clock.sleep(seconds)
        return self.state

    @property
    def state(self) -> ArmState:
        self._require_connected()
        return self._cache.snapshot(self.clock.now())

    def frame_counts(self) -> dict[int, int]:
        """Frames received per CAN ID since connect()."""
        return dict(self._cache.counts)

    # --- sending ---------------------------------------------------------------------------------------
    def _require_connected(self) -> None:
        if self._bus is None:
            raise DriverOperationError(f"PiperArm on {self.channel!r} is not connected: call connect() or use it as a context manager")

    def _send(self, msgs) -> None:
        self._require_connected()
        for m in msgs:
            try:
                self._bus.send(m, timeout=0.01)
            except can.CanError as e:
                raise DriverOperationError(f"sending 0x{m.arbitration_id:03X} on {self.channel} failed ({e}): the bus is not "
                                           f"ACTIVE -- arm off, bus-off, or wrong bitrate") from e

    # --- commands -----------------------------------------------------------------------------------------
    def enable(self) -> ArmState:
        """Enable all six motors and the gripper; confirm from the enable bits (bounded retries)."""
        self._last_sent = None
        st = self.state
        if st.arm_status == 1:
            raise DriverOperationError("the arm is in e-stop (arm_status 1): call recover() first -- the reset cuts motor "
                                       "power and the arm DROPS, support it")
        cfg = self.config
        t_end = self.clock.now() + cfg.enable_timeout
        tries = 0
        while True:
            t_sent = self.clock.now()
            self._send([pp.encode_motor_enable(pp.ALL_MOTORS, True)])
            tries += 1
            self.clock.sleep(cfg.enable_retry)
            st = self.state
            if self._cache.low_speed_since(t_sent) and st.all_enabled:
                break
            if self.clock.now() >= t_end:
                missing = [f"J{j + 1} (status 0x{s:02X})" for j, (e, s) in enumerate(zip(st.motor_enabled, st.motor_status)) if not e]
                raise DriverInitError(f"motor {', '.join(missing) or '? (no fresh 0x261-0x266 status)'} did not enable after "
                                      f"{tries} tries of 0x471 in {cfg.enable_timeout:g} s: check that motor's power and "
                                      f"cable, clear its error (gpdap doctor), then retry")
        for _ in range(max(1, round(cfg.enable_timeout / cfg.enable_retry))):
            self._send([pp.encode_gripper_command(st.gripper_width, cfg.gripper_effort, enable=True, clear_error=True)])
            self.clock.sleep(cfg.enable_retry)
            st = self.state
            if st.gripper_enabled and st.t_gripper > self.clock.now() - cfg.enable_retry:
                break
        else:
            raise DriverInitError(f"the gripper did not enable (0x2A8 status 0x{self._cache.gripper.status:02X}): check its cable, "
                                  f"then retry")
        self._send([pp.encode_mode(speed_percent=cfg.speed_percent)])
        return st

    def disable(self) -> None:
        """Cut motor power. WARNING: the arm drops under gravity unless it is supported."""
        self._last_sent = None
        warnings.warn("PiperArm.disable(): motor power is cut and the arm DROPS unless it rests on its limits or is "
                      "supported", RuntimeWarning, stacklevel=2)
        self._send([pp.encode_motor_enable(pp.ALL_MOTORS, False),
                    pp.encode_gripper_command(self._cache.gripper.width, 0.0, enable=False)])

    def stop(self) -> None:
        """The firmware's damped stop (0x150 01): no stiffness, strong damping -- the arm lowers slowly."""
        self._last_sent = None
        self._send([pp.encode_estop()])

    def recover(self) -> None:
        """Leave e-stop / clear errors (0x150 02). WARNING: motor power is cut, the arm DROPS; enable() after."""
        warnings.warn("PiperArm.recover(): the reset cuts motor power and the arm DROPS unless supported",
                      RuntimeWarning, stacklevel=2)
        self._send([pp.encode_resume()])
        self.clock.sleep(0.05)

    def gripper(self, width: float, effort: float | None = None) -> float:
        """Command the gripper opening [m] (safety-gated) at ``effort`` [N*m]; returns the width sent."""
        w = self.safety.check_gripper(width)
        self._send([pp.encode_gripper_command(w, self.config.gripper_effort if effort is None else effort, enable=True)])
        return w

    def move_to(self, q, *, limits=None, gripper: float | None = None) -> StreamResult:
        """Plan a jerk-limited motion from the measured joints to ``q`` [rad] (ruckig) and stream it."""
        from gpdap.kinematics.trajectory import TrajectoryLimits, plan_joint_trajectory

        traj = plan_joint_trajectory(self.state.q, q, limits=limits or TrajectoryLimits(), gate=self.safety)
        return self.stream(traj, gripper=gripper)

    # --- streaming ----------------------------------------------------------------------------------------
    def _watchdog(self, now: float, stopping: str = "streaming stopped and the arm e-stopped") -> None:
        if self._bus_off:
            raise DriverOperationError(f"CAN bus-off on {self.channel}: {stopping} (check wiring/termination and the arm's power)")
        if self._rx_error is not None:
            raise DriverOperationError(f"CAN receive failed on {self.channel}: {self._rx_error}")
        age = now - self._cache.joint_age_ref()
        if not age <= self.config.watchdog:
            raise DriverTimeoutError(f"no joint feedback for {age * 1e3:.0f} ms (watchdog {self.config.watchdog * 1e3:.0f} ms): "
                                     f"{stopping}; check the CAN cable and adapter")
        st = self._cache.status
        if st is not None and (st.arm_status != 0 or st.err_code != 0):
            s = self._cache.snapshot(now)
            raise DriverOperationError(f"the arm reports {s.arm_status_name} (arm_status {s.arm_status}, err_code "
                                       f"0x{s.err_code:04X}{': ' + s.error_text() if s.err_code else ''}): {stopping}")
        lost = [j + 1 for j, b in enumerate(self._cache.motor_status) if not b & 0x40]
        if lost:
            raise DriverOperationError(f"motor J{lost[0]} reports disabled: {stopping} (call enable() again)")

    def _safe_stop(self) -> None:
        try:
            self.stop()
        except DriverError as e:
            log.warning("could not send the e-stop: %s", e)

    def stream(self, trajectory, *, gripper=None) -> StreamResult:
        """Send joint targets at 1/dt (200 Hz for the default trajectories) in CAN / MOVE J mode.

        ``gripper``: None, one width [m] sent with the first target, or (N,) widths, one per cycle.
        Samples are never skipped (that would double a step): a missed cycle delays the rest of the
        motion by one period and is counted in ``result.stats.missed``.
        """
        Q, dt = _as_samples(trajectory)
        N = len(Q)
        G = g_once = None
        if gripper is not None and np.ndim(gripper) == 0:
            g_once = self.safety.check_gripper(gripper)
        elif gripper is not None:
            G = np.array([self.safety.check_gripper(w) for w in np.asarray(gripper, float).reshape(-1)])
            if G.shape != (N,):
                raise ConfigError(f"gripper needs one width per trajectory sample ({N}), got {G.shape[0]}")
        T, QC, QF, TF = np.full(N, np.nan), np.full((N, 6), np.nan), np.full((N, 6), np.nan), np.full(N, np.nan)
        timer = CycleTimer(dt, self.clock, name=f"PiperArm.stream {self.channel}")
        mode = pp.encode_mode(speed_percent=self.config.speed_percent)
        k = 0

        def result(completed: bool, error: str | None = None) -> StreamResult:
            return StreamResult(t=T[:k], q_cmd=QC[:k], q_fb=QF[:k], t_fb=TF[:k], gripper_cmd=None if G is None else G[:k],
                                stats=timer.stats(), completed=completed, error=error)

        try:  # before the first frame: refuse without sending anything (the arm holds where it is)
            self._watchdog(self.clock.now(), stopping="nothing was sent")
            q_prev = self.stream_start()
            self.safety.check_trajectory(Q, q_prev)
        except (DriverError, SafetyError) as e:
            self._last_sent = None
            e.result = result(False, str(e))
            raise
        rt_prev = set_fifo(self.config.rt_priority, what="PiperArm.stream thread") if not self.clock.simulated else None
        try:
            timer.start(self._first_slot(dt))
            for k in range(N):  # noqa: B007 -- k is read by result()
                timer.wait()
                now = self.clock.now()
                self._watchdog(now)
                q_cmd = self.safety.check(Q[k], q_prev)
                msgs = [mode, *pp.encode_joint_command(q_cmd)]
                if G is not None:
                    msgs.append(pp.encode_gripper_command(G[k], self.config.gripper_effort))
                elif k == 0 and g_once is not None:
                    msgs.append(pp.encode_gripper_command(g_once, self.config.gripper_effort))
                self._send(msgs)
                T[k], QC[k], TF[k] = now, q_cmd, self._cache.joint_age_ref()
                QF[k] = self._cache.q
                q_prev = self._last_sent = q_cmd
            k = N
        except SafetyError as e:
            self._last_sent = None
            e.result = result(False, str(e))
            raise
        except DriverError as e:
            self._safe_stop()
            e.result = result(False, str(e))
            raise
        except BaseException:
            self._safe_stop()
            raise
        finally:
            restore(rt_prev)
        return result(True)

    def stream_start(self) -> np.ndarray:
        """The joint vector a new stream's first target is stepped from (the gate's ``max_step`` rule): the
        last target sent since :meth:`enable` while the measured joints are within
        ``config.resume_tolerance`` of it, else the measured joints. A planner that starts its trajectory
        here hands the gate a path it passes."""
        q_meas = self.state.q.copy()
        last = self._last_sent
        if last is not None and np.abs(last - q_meas).max() <= self.config.resume_tolerance:
            return last.copy()
        return q_meas

    def _first_slot(self, dt: float) -> float | None:
        """Anchor of the stream's fixed grid: ``stream_phase`` of a feedback cycle after the joint
        feedback bursts, the first such instant from now on (None = now; always None on a
        simulated clock). With a grid period that is a multiple of 5 ms every slot keeps that phase.

        The bursts' phase is the median, over the last 20 bursts (100 ms), of the interface's stamp
        of each 0x2A5 (socketcan: the kernel's receive time; virtual: the sender's clock) taken
        modulo 5 ms: it does not move with how long this process took to read a frame, nor with
        one burst the arm sent late. Where the stamps are not on the wall clock (some adapters
        stamp with their own counter), the newest joint frame's arrival in the receive thread is
        the reference instead."""
        phase = self.config.stream_phase
        if phase is None or self.clock.simulated:
            return None
        now = self.clock.now()
        P = FEEDBACK_PERIOD
        stamps = np.array(self._joint_stamps.copy()) - (time.time() - time.monotonic())  # -> monotonic
        stamps = stamps[(stamps >= now - 0.2) & (stamps <= now + 1e-3)]
        if stamps.size:
            ref = stamps[-1]
            t_fb = ref + float(np.median(np.mod(stamps - ref + P / 2, P) - P / 2))
        else:
            t_fb = float(np.max(self._cache.t_joint3))
            if not math.isfinite(t_fb):
                return None
        t0 = t_fb + phase * P
        return t0 + max(0, math.ceil((now - t0) / P)) * P


__all__ = ["PiperArm", "PiperConfig", "StreamResult", "ArmState", "INTERFACES"]
