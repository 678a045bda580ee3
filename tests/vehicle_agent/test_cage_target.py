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


def test_window_fits_equal_least_squares_on_each_windows_readings():
    """Many windows of lossy rows fitted at once give, window by window, numpy's least-squares solution on just
    that window's kept readings (to 1e-9 m), and a pure sinusoid of the design period is recovered exactly."""
    import numpy as np

    from vehicle_agent.cage_target import sine_fit_windows

    rng = np.random.default_rng(4)
    period = 20.0
    t = np.broadcast_to(np.arange(1200) * 0.125, (3, 1200))
    z = 3.0 + 0.4 * np.sin(2 * np.pi * t / 17.0 + rng.uniform(0, 6, (3, 1))) + 0.02 * rng.standard_normal((3, 1200))
    valid = rng.random((3, 1200)) > 0.3
    row = rng.integers(0, 3, 40)
    hi = np.array([int(rng.choice(np.flatnonzero(valid[r, 200:]))) + 200 for r in row])
    lo = hi - rng.integers(60, 161, 40)  # 7.5 to 20 s: each spans over a quarter period
    mean, a, b = sine_fit_windows(t, z, valid, row, lo, hi, period)
    w = 2 * np.pi / period
    for j in range(40):
        keep = np.flatnonzero(valid[row[j], lo[j]:hi[j] + 1]) + lo[j]
        tt, zz = t[row[j], keep], z[row[j], keep]
        coef, *_ = np.linalg.lstsq(np.column_stack([np.ones_like(tt), np.cos(w * tt), np.sin(w * tt)]), zz,
                                   rcond=None)
        assert np.allclose([mean[j], a[j], b[j]], coef, rtol=0, atol=1e-9)
    pure = 2.5 + 0.3 * np.cos(w * t[:1]) - 0.2 * np.sin(w * t[:1])
    one = np.zeros(1, dtype=int)
    fit = sine_fit_windows(t[:1], pure, np.ones((1, 1200), dtype=bool), one, one + 100, one + 260, period)
    assert np.allclose(np.concatenate(fit), [2.5, 0.3, -0.2], rtol=0, atol=1e-12)


def test_a_window_too_short_to_fit_holds_the_newest_depth():
    """Fewer than 3 readings, or a span under a quarter period, hold the newest reading's depth (no motion)."""
    import numpy as np

    from vehicle_agent.cage_target import sine_fit_windows

    t = np.arange(100)[None, :] * 0.125
    z = 3.0 + 0.01 * np.arange(100)[None, :]
    valid = np.ones((1, 100), dtype=bool)
    valid[0, 51:59] = False
    row = np.zeros(3, dtype=int)
    # readings 50, 59 (two kept); 60 .. 99 (4.875 s < 5 s); 59 .. 99 (5.0 s: fitted)
    mean, a, b = sine_fit_windows(t, z, valid, row, np.array([50, 60, 59]), np.array([59, 99, 99]), 20.0)
    assert (mean[0], a[0], b[0]) == (z[0, 59], 0.0, 0.0)
    assert (mean[1], a[1], b[1]) == (z[0, 99], 0.0, 0.0)
    assert a[2] != 0.0 or b[2] != 0.0
