"""Clocks the driver and the mock firmware share: real monotonic time, or a simulated clock.

``PiperArm`` never calls ``time.sleep`` directly: its loops wait on a :class:`Clock`.

* :class:`RealClock` -- ``time.monotonic`` with a sleep that wakes a little early and spins the
  last ``spin_s`` (default 0.2 ms), so a 200 Hz loop keeps sub-millisecond period jitter.
* :class:`SimClock` -- simulated seconds. Nothing moves until someone waits on it:
  ``sleep_until(t)`` first lets every attached device advance to ``t`` (the mock firmware steps
  its MuJoCo physics, applies the CAN commands it has received and emits its feedback frames
  onto the python-can bus), then sets ``now() = t``. The driver, seeing ``clock.simulated``, reads
  its bus without a receive thread right after each wait, so a 10 s motion runs in far less than
  10 s of wall time, deterministically, while every command and every feedback value still
  crosses the bus as a real CAN frame.

One thread waits on a ``SimClock`` at a time (the control loop); devices attach with
:meth:`SimClock.attach`.
"""
from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from typing import Callable


class Clock(ABC):
    """Monotonic seconds and a way to wait for them."""

    simulated: bool = False

    @abstractmethod
    def now(self) -> float:
        """Current time [s]."""

    @abstractmethod
    def sleep_until(self, t: float) -> None:
        """Return once ``now() >= t`` (immediately when it already is)."""

    def sleep(self, dt: float) -> None:
        self.sleep_until(self.now() + max(0.0, float(dt)))


class RealClock(Clock):
    """Wall-clock monotonic time; ``spin_s`` [s] of busy-wait at the end of each sleep."""

    simulated = False

    def __init__(self, spin_s: float = 0.0002):
        self.spin_s = float(spin_s)

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        rest = t - time.monotonic()
        if rest > self.spin_s:
            time.sleep(rest - self.spin_s)
        while time.monotonic() < t:
            pass


class SimClock(Clock):
    """Simulated time that advances only when waited on; attached devices advance with it."""

    simulated = True

    def __init__(self, start: float = 0.0):
        self._t = float(start)
        self._devices: list[Callable[[float], None]] = []
        self._lock = threading.RLock()

    def now(self) -> float:
        return self._t

    def attach(self, advance: Callable[[float], None]) -> None:
        """Register ``advance(t)``: called with the new time before every wait returns."""
        with self._lock:
            if advance not in self._devices:
                self._devices.append(advance)

    def detach(self, advance: Callable[[float], None]) -> None:
        with self._lock:
            if advance in self._devices:
                self._devices.remove(advance)

    def sleep_until(self, t: float) -> None:
        with self._lock:
            if t <= self._t:
                return
            for advance in list(self._devices):
                advance(t)
            self._t = float(t)


__all__ = ["Clock", "RealClock", "SimClock"]
