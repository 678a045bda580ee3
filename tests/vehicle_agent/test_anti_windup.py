"""The anti-windup option of the error-space tracker (off in the thesis, on in the product)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from cagetrack.app.simulate import run_scenario
from cagetrack.scenario import load_scenario
from cagetrack.vehicle import design_model, load_coefficients
from vehicle_agent.controllers.error_space import ErrorSpaceController, design_error_space


def _design():
    return design_error_space(design_model(load_coefficients("aries")), 20.0, "tracking")


def _run(name: str, anti_windup: int):
    sc = load_scenario(name)
    return run_scenario(dataclasses.replace(sc, params={**sc.params, "ES_ANTIWINDUP": anti_windup}))


def test_saturated_compensator_dynamics_are_stable_at_the_chosen_rate():
    """While saturated the compensator's dynamics Ecd - L[1 0] have a double pole at exp(-0.4 dt)."""
    c = ErrorSpaceController(_design(), anti_windup=True, aw_rate_rad_s=0.4)
    closed = c.design.Ecd - np.outer(c.aw_gain, [1.0, 0.0])
    eig = np.linalg.eigvals(closed)
    np.testing.assert_allclose(eig, [math.exp(-0.4 * 0.125)] * 2, atol=1e-6)
    # The thesis compensator itself is an undamped oscillator (|z| = 1): it winds up.
    np.testing.assert_allclose(np.abs(np.linalg.eigvals(c.design.Ecd)), 1.0, atol=1e-12)


def test_unsaturated_steps_are_unchanged_by_anti_windup():
    """Away from the planes limit, the option must not change a single command."""
    d = _design()
    on, off = ErrorSpaceController(d, anti_windup=True), ErrorSpaceController(d, anti_windup=False)
    rng = np.random.default_rng(1)
    for _ in range(200):
        q, th, z = rng.normal(0, 0.005), rng.normal(0, 0.01), 3.0 + rng.normal(0, 0.05)
        a, b = on.update(q, th, z, 3.0), off.update(q, th, z, 3.0)
        assert not a.saturated and not b.saturated
        assert a.planes_rad == b.planes_rad
    np.testing.assert_array_equal(on.xcom, off.xcom)


def test_anti_windup_nearly_halves_the_time_to_zero_error_from_the_surface():
    """Figure 12 (start at 0 m, saturating): |e| < 1 cm at least 30 s sooner with anti-windup, in 55 % of
    the time or less (measured 87.9 s -> 44.6 s: 51 %, nearly half)."""
    off, on = _run("fig12", 0).metrics(), _run("fig12", 1).metrics()
    assert off.settle_s is not None and on.settle_s is not None
    assert on.settle_s < off.settle_s - 30.0
    assert on.settle_s < 0.55 * off.settle_s


def test_anti_windup_turns_windup_overshoot_into_tracking_at_one_metre_thirty_seconds():
    """Figure 15 (1 m, 30 s): without anti-windup the wound-up compensator overshoots the cage's
    deepest point by more than 0.3 m; with it, no more than 5 cm, and zero error comes sooner."""
    off, on = _run("fig15", 0), _run("fig15", 1)
    deepest = off.scenario.cage.mean_m + off.scenario.cage.amplitude_m
    assert off.depth_m.max() - deepest > 0.3
    assert on.depth_m.max() - deepest < 0.05
    assert on.metrics().settle_s < off.metrics().settle_s


def test_anti_windup_cuts_the_error_when_the_amplitude_is_just_beyond_authority():
    """Figure 14 (1 m, 20 s, just above the 0.94 m bound): RMS error over the last 40 s at least
    five times smaller with anti-windup, yet not zero (the planes cannot deliver 1 m)."""
    from cagetrack.app.envelope import authority_bound_m

    assert 0.93 < authority_bound_m(20.0) < 0.95 < 1.0  # 1 m is just beyond the planes' authority
    off, on = _run("fig14", 0).metrics(), _run("fig14", 1).metrics()
    assert on.rms_last40_m < off.rms_last40_m / 5
    assert on.rms_last40_m > 0.005
