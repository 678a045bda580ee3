"""The controllers' contracts beyond the thesis numbers: what they refuse (and say), the gate's inclusive
1 m bound and its change reports, the anti-windup and bumpless design statements, and the sliding
surface's defining properties (left null vector of A - B k, unit length, first entry negative)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cagetrack.errors import DesignError, NonFiniteInputError, OutOfRangeError
from cagetrack.vehicle import design_model, load_coefficients
from vehicle_agent.controllers.error_space import ErrorSpaceController, design_error_space, resolve_poles
from vehicle_agent.controllers.sliding_mode import SlidingModeController, SlidingModeGains, design_sliding_surface


@pytest.fixture(scope="module")
def model():
    return design_model(load_coefficients("aries"))


@pytest.fixture(scope="module")
def design(model):
    return design_error_space(model, 20.0, "tracking")


# --- error-space design -------------------------------------------------------------------------

def test_default_pole_set_is_the_tracking_set(model, design):
    """Without a pole argument the design uses IV.C.3's tracking set."""
    np.testing.assert_array_equal(design_error_space(model, 20.0).K, design.K)


def test_design_keeps_its_period_and_the_internal_model(model):
    """The design keeps its cage period and Ec = Ar = [[0, 1], [-w^2, 0]] (eq 50) with w = 2 pi / 20 s."""
    design = design_error_space(model, 20.0, "tracking")  # built here, not shared: this test checks the build
    w = 2 * math.pi / 20.0
    assert design.cage_period_s == 20.0 and design.dt_s == 0.125
    np.testing.assert_allclose(design.Ec, [[0.0, 1.0], [-(w**2), 0.0]], rtol=0, atol=1e-15)


def test_any_positive_period_designs_and_zero_or_negative_times_are_refused(model):
    """A 0.5 s period is a valid (if fast) cage; a zero or negative period or sample time is refused with
    the reason, and a NaN sample time as non-finite."""
    assert design_error_space(model, 0.5).omega_rad_s == pytest.approx(4 * math.pi)
    for period, dt in ((0.0, 0.125), (-20.0, 0.125), (20.0, 0.0), (20.0, -0.125)):
        with pytest.raises(OutOfRangeError) as info:
            design_error_space(model, period, dt_s=dt)
        assert str(info.value) == "cage_period_s and dt_s must be positive"
    with pytest.raises(NonFiniteInputError):
        design_error_space(model, 20.0, dt_s=math.nan)


def test_a_pole_on_the_imaginary_axis_is_refused(model):
    """Open left half plane: a pole with real part exactly 0 is refused."""
    with pytest.raises(DesignError, match="open left half plane"):
        design_error_space(model, 20.0, [-0.4, -0.42, 0.0, -0.44, -0.45])


def test_pole_placement_failure_is_a_design_error_with_the_cause(model):
    """Five equal poles cannot be placed with one input (multiplicity beyond rank B): a DesignError saying so."""
    with pytest.raises(DesignError) as info:
        design_error_space(model, 20.0, [-0.5] * 5)
    assert str(info.value).startswith("pole placement failed: ")


def test_pole_names_and_numbers_are_checked_with_clear_reasons():
    """An unknown set name lists the known ones; a NaN pole is refused naming the poles."""
    with pytest.raises(DesignError) as info:
        resolve_poles("fastest")
    assert str(info.value) == "unknown pole set 'fastest'; known: tracking, damped"
    with pytest.raises(NonFiniteInputError, match="^poles"):
        resolve_poles([-0.4, math.nan, -0.43, -0.44, -0.45])


# --- error-space controller ---------------------------------------------------------------------

@pytest.mark.parametrize("arg", ["gate_m", "planes_limit_rad", "aw_rate_rad_s"])
def test_controller_settings_must_be_finite_and_positive(design, arg):
    """Each of gate, planes limit and anti-windup rate: NaN is non-finite, 0 is out of range (with the reason)."""
    with pytest.raises(NonFiniteInputError):
        ErrorSpaceController(design, **{arg: math.nan})
    with pytest.raises(OutOfRangeError) as info:
        ErrorSpaceController(design, **{arg: 0.0})
    assert str(info.value) == "gate_m, planes_limit_rad and aw_rate_rad_s must be positive"


def test_controller_defaults_are_the_thesis_settings(design):
    """1 m gate, 0.4 rad limit, anti-windup off (the thesis flew none), 0.4 rad/s anti-windup rate."""
    ctl = ErrorSpaceController(design)
    assert (ctl.gate_m, ctl.planes_limit_rad, ctl.anti_windup, ctl.aw_rate_rad_s) == (1.0, 0.4, False, 0.4)


@pytest.mark.parametrize("rate", [0.4, 1.0])
def test_anti_windup_gain_places_a_double_pole_at_the_rate(design, rate):
    """eig(Ecd - L [1 0]) = {exp(-rate dt)} twice: the saturated compensator decays at ``rate`` rad/s."""
    ctl = ErrorSpaceController(design, aw_rate_rad_s=rate)
    assert ctl.aw_rate_rad_s == rate
    closed = design.Ecd - np.outer(ctl.aw_gain, [1.0, 0.0])
    np.testing.assert_allclose(np.linalg.eigvals(closed), [math.exp(-rate * design.dt_s)] * 2, atol=1e-6)


def test_gate_is_open_at_exactly_one_metre(design):
    """Section V.A holds the compensator at zero while |e| > 1 m: at |e| = 1 m it runs."""
    ctl = ErrorSpaceController(design)
    out = ctl.update(0.0, 0.0, 4.0, 3.0)
    assert out.gate_open is True
    np.testing.assert_allclose(ctl.xcom, design.Fcd * 1.0, rtol=0, atol=1e-15)


def test_gate_changes_are_reported_once_each_way(design):
    """A first closed step is not a change; opening, then closing, are each reported once; staying is not."""
    ctl = ErrorSpaceController(design)
    errors = [2.0, 2.0, 0.5, 0.5, -1.5, -1.5, 0.2]
    changed = [ctl.update(0.0, 0.0, 3.0 + e, 3.0).gate_changed for e in errors]
    assert changed == [False, False, True, False, True, False, True]
    ctl.reset()
    assert ctl.update(0.0, 0.0, 3.2, 3.0).gate_changed is True  # opening after a reset is reported
    ctl.reset()
    assert ctl.update(0.0, 0.0, 5.0, 3.0).gate_changed is False


def test_update_reports_its_parts_and_they_sum_to_the_planes(design):
    """ucomp (the compensator state before the step) plus ufb is the unsaturated planes command."""
    ctl = ErrorSpaceController(design)
    ctl.update(0.0, 0.0, 3.3, 3.0)
    x1 = float(ctl.xcom[0])
    out = ctl.update(0.01, -0.02, 3.25, 3.0)
    k3, k4, k5 = design.feedback_gains
    assert out.ucomp_rad == x1
    assert out.ufb_rad == pytest.approx(-k3 * 0.01 - k4 * -0.02 - k5 * 0.25, abs=1e-15)
    assert out.planes_rad == pytest.approx(out.ucomp_rad + out.ufb_rad, abs=1e-15)


@pytest.mark.parametrize("pos", range(4))
def test_update_refuses_any_non_finite_input(design, pos):
    """NaN in q, theta, depth or command is refused."""
    args = [0.0, 0.0, 3.0, 3.0]
    args[pos] = math.nan
    with pytest.raises(NonFiniteInputError):
        ErrorSpaceController(design).update(*args)


@pytest.mark.parametrize("pos", range(5))
def test_bumpless_start_refuses_any_non_finite_input(design, pos):
    """NaN in planes, q, theta, depth or command is refused by initialise_bumpless."""
    args = [0.1, 0.0, 0.0, 3.0, 3.0]
    args[pos] = math.nan
    with pytest.raises(NonFiniteInputError):
        ErrorSpaceController(design).initialise_bumpless(*args)


def test_bumpless_start_has_zero_compensator_slope(design):
    """After initialise_bumpless the compensator output ucomp = xcom1 starts with zero rate:
    xcom1' = (Ec xcom + Fc e)[0] = 0 (and the first planes command is the one given)."""
    ctl = ErrorSpaceController(design)
    e = 0.6
    ctl.initialise_bumpless(0.15, 0.01, -0.02, 3.0 + e, 3.0)
    slope = (design.Ec @ ctl.xcom + design.Fc * e)[0]
    assert slope == pytest.approx(0.0, abs=1e-15)
    assert ctl.update(0.01, -0.02, 3.0 + e, 3.0).planes_rad == pytest.approx(0.15, abs=1e-12)


# --- sliding mode -------------------------------------------------------------------------------

@pytest.mark.parametrize("field", ["s0", "s1", "s2", "k0", "k1", "gain", "eta", "phi"])
def test_every_sliding_gain_must_be_finite(field):
    """A NaN in any surface coefficient, feedback gain, G, eta or phi is refused."""
    s, k = [-0.7693, -0.6385, 0.0221], [-0.4105, 0.1086]
    kw = {"gain": 1.2801, "eta": 1.0, "phi": 0.5}
    if field[0] == "s":
        s[int(field[1])] = math.nan
    elif field[0] == "k":
        k[int(field[1])] = math.nan
    else:
        kw[field] = math.nan
    with pytest.raises(NonFiniteInputError) as info:
        SlidingModeGains(s=tuple(s), k=tuple(k), **kw)
    assert str(info.value).startswith(f"{field} must be finite")


def test_zero_boundary_layer_reason():
    """phi = 0 would divide by zero in tanh(sigma / phi): refused with the value."""
    with pytest.raises(OutOfRangeError) as info:
        SlidingModeGains(phi=0.0)
    assert str(info.value) == "phi must be positive, got 0.0"


def test_sliding_planes_limit_must_be_positive():
    """A zero planes limit is refused with the reason."""
    with pytest.raises(OutOfRangeError) as info:
        SlidingModeController(planes_limit_rad=0.0)
    assert str(info.value) == "planes_limit_rad must be positive"


def test_sliding_output_error_and_saturation_flag():
    """error_m = depth - command (positive when too deep); saturated only when the limit cuts the command."""
    ctl = SlidingModeController()
    near = ctl.update(0.0, 0.0, 3.1, 3.0)
    assert near.error_m == pytest.approx(0.1) and near.saturated is False and abs(near.planes_rad) < 0.4
    far = ctl.update(0.0, 0.0, 13.0, 3.0)
    assert far.error_m == pytest.approx(10.0) and far.saturated is True and far.planes_rad == -0.4


def test_sliding_surface_needs_a_zero_pole():
    """Without a pole at zero there is no surface (eq 16/17): refused with the reason."""
    A = np.array([[0.0, -1.0], [1.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(DesignError) as info:
        design_sliding_surface(A, B, (-1.0, -2.0))
    assert str(info.value) == "a sliding surface needs one pole at zero"


def test_sliding_surface_is_the_unit_left_null_vector_with_negative_first_entry():
    """On an undamped oscillator (s's entries of opposite sign), s Ac = 0, |s| = 1 and s[0] < 0."""
    A = np.array([[0.0, -1.0], [1.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    s, k = design_sliding_surface(A, B, (0.0, -1.0))
    Ac = A - B @ k.reshape(1, -1)
    np.testing.assert_allclose(s @ Ac, [0.0, 0.0], atol=1e-12)
    assert np.linalg.norm(s) == pytest.approx(1.0, abs=1e-12)
    assert s[0] < 0 < s[1]
    np.testing.assert_allclose(s, [-math.sqrt(0.5), math.sqrt(0.5)], atol=1e-12)
