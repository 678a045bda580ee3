"""The cage target keeps a prediction through setpoint gaps."""

from __future__ import annotations

import math

import pytest

from vehicle_agent.cage_target import CageSetpoint, CageTarget


def cage(t: float) -> float:
    return 3.0 + 0.5 * math.sin(2 * math.pi * t / 20.0 + 0.3)


def test_fresh_setpoint_is_used_as_is():
    """With a setpoint stamped now, the target is exactly that depth."""
    target = CageTarget(20.0)
    target.push(CageSetpoint(3.2, 0.1, 5.0))
    assert target.depth_at(5.0) == 3.2
    assert not target.is_stale(5.5)


def test_gap_is_bridged_by_the_internal_model():
    """After a 5 s gap the predicted cage depth is within 1 mm of the true sinusoid."""
    target = CageTarget(20.0, stale_s=1.0)
    for k in range(int(30 / 0.125)):
        t = k * 0.125
        target.push(CageSetpoint(cage(t), 0.0, t))
    last = (int(30 / 0.125) - 1) * 0.125
    for dt in (2.0, 5.0, 10.0):
        assert target.is_stale(last + dt)
        assert target.depth_at(last + dt) == pytest.approx(cage(last + dt), abs=1e-3)


def test_late_setpoint_ignored():
    """A setpoint older than the newest is ignored, so reordering cannot move the target back."""
    target = CageTarget(20.0)
    assert target.push(CageSetpoint(3.0, 0.0, 2.0))
    assert not target.push(CageSetpoint(9.0, 0.0, 1.0))
    assert target.latest.depth_m == 3.0


def test_nan_setpoint_refused():
    """A NaN setpoint cannot even be built."""
    with pytest.raises(ValueError):
        CageSetpoint(math.nan, 0.0, 0.0)
