"""The tracking envelope: the planes' authority bound against what the designs really track."""

from __future__ import annotations

import numpy as np
import pytest

from cagetrack.app.envelope import (
    PRODUCT_PARAMS,
    THESIS_PARAMS,
    authority_bound_m,
    max_tracked_amplitude_m,
    square_wave_bound_m,
    tracks,
)
from cagetrack.vehicle import full_model, load_coefficients


def test_bound_is_the_planes_limit_times_the_eq51_frequency_response():
    """0.4 |C (j w I - A)^-1 B| of eq 51/52 at w = 2 pi / T, computed here by hand."""
    m = full_model(load_coefficients("aries"))
    for period in (12.0, 20.0, 30.0, 60.0):
        w = 2 * np.pi / period
        g = (m.C @ np.linalg.solve(1j * w * np.eye(4) - m.A, m.B)).item()
        assert authority_bound_m(period) == pytest.approx(0.4 * abs(g), rel=1e-9)


def test_bound_grows_with_period():
    """Slower cages need less pitch per metre: the bound rises monotonically from 12 s to 60 s."""
    bounds = [authority_bound_m(T) for T in np.linspace(12, 60, 13)]
    assert all(b2 > b1 for b1, b2 in zip(bounds, bounds[1:], strict=False))


def test_twenty_second_design_tracks_half_a_metre_but_not_one_metre():
    """Physics sanity: 0.5 m at 20 s is inside the 0.94 m bound and tracked with zero error;
    1 m is beyond it, so no zero-error tracking (the planes must saturate)."""
    assert 0.5 < authority_bound_m(20.0) < 1.0
    assert authority_bound_m(20.0) == pytest.approx(0.94, abs=0.005)
    assert tracks(0.5, 20.0, THESIS_PARAMS, "zero")
    assert not tracks(1.0, 20.0, THESIS_PARAMS, "zero")
    assert not tracks(1.0, 20.0, PRODUCT_PARAMS, "zero")


@pytest.mark.slow
@pytest.mark.parametrize("period_s", [20.0, 30.0])
@pytest.mark.parametrize("params", [THESIS_PARAMS, PRODUCT_PARAMS], ids=["thesis", "product"])
def test_simulated_amplitude_stays_under_the_bounds(period_s, params):
    """Zero-error amplitude never above 0.4|G| (0.5 % for ZOH and bisection); the 1 cm
    amplitude never above the 4/pi square-wave limit plus the 1 cm allowance; and both far
    above nothing (at least 70 % of the bound is tracked)."""
    bound = authority_bound_m(period_s)
    zero = max_tracked_amplitude_m(period_s, params, "zero")
    near = max_tracked_amplitude_m(period_s, params, "1cm")
    assert 0.7 * bound < zero <= 1.005 * bound
    assert zero <= near + 0.005 * bound
    assert near <= square_wave_bound_m(period_s) + 0.015
