"""A loop timer that paces a control loop on a fixed grid, counts overruns and summarises jitter.

After LeRobot's ``utils/cycle_timer.py``, but the grid never moves: cycle ``k`` is due at
``t0 + k * period``. A slot already past is run at once; when it is more than a whole period
late, the slots wholly missed are skipped and counted, and the loop runs the latest due slot now
-- it never re-anchors, so the next wake-ups fall on the original grid::

    timer = CycleTimer(0.005, clock)
    for k in range(n):
        timer.wait()          # sleeps until slot k (or the next free one)
        ...                   # the cycle's work
    print(timer.stats())      # achieved rate, period jitter p50/p99/max, missed cycles
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from gpdap.drivers.clock import Clock, RealClock
from gpdap.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class CycleStats:
    """What a loop achieved: periods are wake-to-wake [s], jitter = |period - nominal| [s]."""

    cycles: int
    period: float  # [s] nominal
    rate_hz: float  # achieved, cycles over elapsed time
    jitter_p50: float  # [s]
    jitter_p99: float  # [s]
    jitter_max: float  # [s]
    missed: int  # slots skipped because a cycle overran

    def __str__(self) -> str:
        return (f"{self.cycles} cycles at {self.rate_hz:.1f} Hz (nominal {1 / self.period:.0f} Hz); period jitter "
                f"p50 {self.jitter_p50 * 1e3:.3f} ms, p99 {self.jitter_p99 * 1e3:.3f} ms, max {self.jitter_max * 1e3:.3f} ms; "
                f"{self.missed} missed cycles")


class CycleTimer:
    """Pace a loop at ``period`` [s] on ``clock``; record wake times for :meth:`stats`."""

    def __init__(self, period: float, clock: Clock | None = None, *, name: str = "loop"):
        if not (period > 0 and math.isfinite(period)):
            raise ConfigError(f"period must be a positive number of seconds, got {period!r}")
        self.period = float(period)
        self.clock = clock or RealClock()
        self.name = name
        self.t0: float | None = None
        self._k = 0
        self.missed = 0
        self._wakes: list[float] = []

    def start(self, t0: float | None = None) -> None:
        """Anchor slot 0 at ``t0`` (default: now)."""
        self.t0 = self.clock.now() if t0 is None else float(t0)
        self._k = 0
        self.missed = 0
        self._wakes = []

    def wait(self) -> float:
        """Sleep until the next slot; returns the wake time."""
        if self.t0 is None:
            self.start()
        due = self.t0 + self._k * self.period
        now = self.clock.now()
        late = int((now - due) // self.period) if now > due + self.period else 0
        if late > 0:
            self.missed += late
            self._k += late
            due = self.t0 + self._k * self.period
            if self.missed == late or self.missed % 100 < late:
                log.warning("%s: cycle overran by %.1f ms; %d cycles missed so far", self.name,
                            (now - due + self.period) * 1e3, self.missed)
        self.clock.sleep_until(due)
        t = self.clock.now()
        self._wakes.append(t)
        self._k += 1
        return t

    @property
    def cycles(self) -> int:
        return len(self._wakes)

    def stats(self) -> CycleStats:
        w = np.asarray(self._wakes)
        if w.size < 2:
            return CycleStats(cycles=int(w.size), period=self.period, rate_hz=float("nan"), jitter_p50=float("nan"),
                              jitter_p99=float("nan"), jitter_max=float("nan"), missed=self.missed)
        jit = np.abs(np.diff(w) - self.period)
        return CycleStats(cycles=int(w.size), period=self.period, rate_hz=float((w.size - 1) / (w[-1] - w[0])),
                          jitter_p50=float(np.percentile(jit, 50)), jitter_p99=float(np.percentile(jit, 99)),
                          jitter_max=float(jit.max()), missed=self.missed)


__all__ = ["CycleTimer", "CycleStats"]
