"""The stamp guard (vehicle_agent.clock): one frame can never move the vehicle's time."""

from __future__ import annotations

import pytest

from cagetrack.errors import CagetrackError
from vehicle_agent.clock import Stamp, StampGuard


def test_stamp_guard_refuses_the_future_and_uses_the_next_good_stamp():
    """One stamp 1000 s ahead is refused; the next correct one is new; the clock never moved."""
    g = StampGuard(2.0, 4)
    assert g.offer(0) is Stamp.NEW and g.offer(125_000) is Stamp.NEW
    assert g.offer(1_000_250_000) is Stamp.REFUSED and g.first_of_episode
    assert g.offer(250_000) is Stamp.NEW and g.last_us == 250_000
    assert g.offer(250_000) is Stamp.REPEAT
    assert g.offer(125_000) is Stamp.LATE
    assert g.offer(-10_000_000) is Stamp.REFUSED  # the far past


def test_stamp_guard_reports_once_per_episode_and_rebases_only_on_agreeing_stamps():
    """Scattered bad stamps never re-base and are reported once; four agreeing ones re-base the time."""
    g = StampGuard(2.0, 4)
    g.offer(0)
    firsts = []
    for k in range(1, 40):
        g.offer(k * 125_000)
        v = g.offer(10**12 + k * 10**9)  # each far from the last: no agreement
        assert v is Stamp.REFUSED
        firsts.append(g.first_of_episode)
    assert firsts.count(True) == 1
    verdicts = [g.offer(500_000_000 + k * 125_000) for k in range(4)]
    assert verdicts == [Stamp.REFUSED] * 3 + [Stamp.REBASED]
    assert g.last_us == 500_375_000


def test_stamp_guard_refuses_a_rule_that_cannot_work():
    """A jump limit of 0 s, NaN, or a re-base of one stamp (which one frame would make) is refused."""
    for jump, n in ((0.0, 4), (float("nan"), 4), (2.0, 1)):
        with pytest.raises(CagetrackError):
            StampGuard(jump, n)


def test_time_boot_ms_is_read_nearest_the_vehicles_time():
    """uint32 milliseconds unwrapped near the vehicle's time: 2^32 - 1 at t = 10 s is 1 ms before boot (not 49.7 days
    ahead), and past the wrap the stamps continue the vehicle's timeline."""
    from vehicle_agent.clock import MS_WRAP, unwrap_ms

    assert unwrap_ms(10_000, 10.0) == 10.0
    assert unwrap_ms(MS_WRAP - 1, 10.0) == -0.001
    day50_s = 50 * 86400.0
    assert unwrap_ms(int(day50_s * 1000) % MS_WRAP, day50_s - 0.125) == day50_s
    assert unwrap_ms(9_875, 10.0) == 9.875  # a little in the past stays there
    with pytest.raises(CagetrackError):
        unwrap_ms(0, float("nan"))
