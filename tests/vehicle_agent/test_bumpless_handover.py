"""The bumpless handover option: no jump in the planes when cage tracking takes over."""

from __future__ import annotations

import numpy as np

from cagetrack.app.simulate import run_scenario
from cagetrack.scenario import load_scenario, with_params


def _handoff_jump_rad(trace) -> float:
    k = int(round(trace.handoff_s / trace.scenario.dt_s))
    return abs(trace.planes_rad[k] - trace.planes_rad[k - 1])


def test_bumpless_removes_the_planes_jump_of_a_handoff_with_a_large_error():
    """Handing off at 15 s, the cage at its shallowest 2.5 m and 0.39 m above the vehicle (still diving to
    the 3 m hold depth): the thesis's cold compensator jumps the planes by more than 0.2 rad in one step;
    bumpless makes the step continuous."""
    sc = load_scenario("options-early-handoff")
    cold = run_scenario(with_params(sc, ES_BUMPLESS=0, ES_ANTIWINDUP=0))
    warm = run_scenario(with_params(sc, ES_BUMPLESS=1, ES_ANTIWINDUP=0))
    assert cold.handoff_s == warm.handoff_s == 15.0
    k = int(round(15.0 / sc.dt_s))
    assert cold.cage_m[k] == sc.cage.mean_m - sc.cage.amplitude_m
    assert 0.3 < cold.error_m[k] < 0.5  # a large error, still inside the 1 m gate
    assert _handoff_jump_rad(cold) > 0.2
    assert _handoff_jump_rad(warm) < 1e-6
    # And it still tracks: zero error within 30 s of the handoff.
    assert warm.metrics().settle_after_handoff_s < 30.0


def test_cold_start_is_not_bumpless():
    """Tracking entered before any planes command was applied starts the compensator from zero,
    whatever ES_BUMPLESS says (there is no command to continue)."""
    sc = load_scenario("fig14")
    a = run_scenario(with_params(sc, ES_BUMPLESS=0))
    b = run_scenario(with_params(sc, ES_BUMPLESS=1))
    assert a.mode[0] == b.mode[0] == "cage_tracking"  # tracking from the very first step
    np.testing.assert_array_equal(a.planes_rad, b.planes_rad)
    np.testing.assert_array_equal(a.xcom1, b.xcom1)
