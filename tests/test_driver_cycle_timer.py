"""The loop timer keeps a fixed grid on any clock, counts skipped slots, summarises jitter."""
from __future__ import annotations

import pytest

from gpdap.drivers.clock import RealClock, SimClock
from gpdap.drivers.cycle_timer import CycleTimer
from gpdap.errors import ConfigError


def test_grid_is_kept_and_overruns_are_counted():
    clock = SimClock(10.0)
    seen = []
    clock.attach(seen.append)  # a device advanced by every wait
    timer = CycleTimer(0.005, clock)
    timer.start()
    wakes = [timer.wait() for _ in range(3)]
    assert wakes == pytest.approx([10.0, 10.005, 10.010])
    clock.sleep(0.012)  # the cycle's work overran: now 10.022, slot 3 (10.015) is more than a period late
    t = timer.wait()
    assert t == pytest.approx(10.022) and timer.missed == 1  # slot 3 skipped, slot 4 (10.020) runs at once
    assert timer.wait() == pytest.approx(10.025)  # and the grid is unchanged
    assert seen and seen[-1] == pytest.approx(10.025)
    s = timer.stats()
    assert s.cycles == 5 and s.missed == 1 and s.jitter_max == pytest.approx(0.007)


def test_real_clock_paces_close_to_the_period():
    clock = RealClock()
    timer = CycleTimer(0.005, clock)
    t0 = clock.now()
    for _ in range(40):
        timer.wait()
    s = timer.stats()
    # never faster than the grid (a starved machine may make it slower: those slots count as missed)
    assert s.cycles == 40 and s.rate_hz <= 200.5 and clock.now() - t0 >= (39 + s.missed) * 0.005 - 1e-4


def test_bad_period_is_refused():
    with pytest.raises(ConfigError):
        CycleTimer(0.0)
