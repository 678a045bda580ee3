"""The vehicle agent's parameter declarations: the custom pole set (five poles of the error-space design,
IV.C.3), the pole-set choice, and the thesis's settings."""

from __future__ import annotations

import numpy as np
import pytest

from cagetrack.errors import OutOfRangeError
from vehicle_agent.params import (
    POLE_SET_NAMES,
    SPECS,
    THESIS_OVERRIDES,
    _custom_pole_specs,
    default_params,
    poles_from_params,
)

#: IV.C.3's tracking poles: 1.1 x (-0.40, -0.42, -0.43, -0.44, -0.45) rad/s, all real.
TRACKING_POLES = (-0.44, -0.462, -0.473, -0.484, -0.495)


def test_custom_pole_specs_declare_five_poles_in_rad_s():
    """ES_P1_RE ... ES_P5_IM: one real and one imaginary part per pole of the five-state design, in rad/s."""
    specs = _custom_pole_specs()
    assert [s.name for s in specs] == [f"ES_P{i}_{part}" for i in range(1, 6) for part in ("RE", "IM")]
    assert {s.unit for s in specs} == {"rad/s"}
    assert all(len(s.name) <= 16 for s in specs)  # MAVLink param_id
    start = SPECS.index(specs[0])
    assert tuple(specs) == SPECS[start:start + 10]  # the store declares exactly these (the failsafes follow)


def test_custom_real_parts_are_confined_to_the_open_left_half_plane():
    """A real part must be in [-20, -0.001] rad/s: a pole on or right of the imaginary axis is unstable."""
    for s in _custom_pole_specs()[::2]:
        assert (s.minimum, s.maximum) == (-20.0, -1e-3)
        assert not s.integer and "real part" in s.description
        with pytest.raises(OutOfRangeError):
            s.validate(0.0)
        assert s.validate(-1e-3) == -1e-3 and s.validate(-20.0) == -20.0


def test_custom_imaginary_parts_span_plus_minus_20_rad_s():
    """An imaginary part may be +-20 rad/s (a conjugate pair needs both signs); its default is 0."""
    for s in _custom_pole_specs()[1::2]:
        assert (s.minimum, s.maximum, s.default) == (-20.0, 20.0, 0.0)
        assert not s.integer and "imaginary part" in s.description and "conjugate" in s.description


def test_custom_defaults_are_the_tracking_set_so_switching_to_custom_changes_nothing():
    """Each custom pole defaults to IV.C.3's tracking pole of its index, numbered from 1 in the description."""
    specs = _custom_pole_specs()
    np.testing.assert_allclose([s.default for s in specs[::2]], TRACKING_POLES, rtol=0, atol=1e-12)
    for i, s in enumerate(specs[::2], start=1):
        assert s.description.startswith(f"custom pole {i}, ")
    custom = poles_from_params(default_params(ES_POLE_SET=2))
    np.testing.assert_allclose(custom, np.array(TRACKING_POLES, dtype=complex), rtol=0, atol=1e-12)


def test_pole_set_parameter_selects_by_index():
    """ES_POLE_SET 0, 1, 2 are tracking, damped, custom; custom reads the ten ES_P* values."""
    assert POLE_SET_NAMES == ("tracking", "damped", "custom")
    assert poles_from_params(default_params()) == "tracking"
    assert poles_from_params(default_params(ES_POLE_SET=1)) == "damped"
    p = default_params(ES_POLE_SET=2, ES_P2_RE=-0.3, ES_P2_IM=0.2, ES_P3_RE=-0.3, ES_P3_IM=-0.2)
    np.testing.assert_allclose(poles_from_params(p), [-0.44, -0.3 + 0.2j, -0.3 - 0.2j, -0.484, -0.495], rtol=0,
                               atol=1e-12)


def test_thesis_overrides_turn_both_improvements_off():
    """The thesis flew neither anti-windup nor bumpless handover nor any at-sea capability; the product has all on
    but the feedforward bank (off by default: measured worse over the Monte Carlo)."""
    switches = ("ES_ANTIWINDUP", "ES_BUMPLESS", "TRK_LAW", "EST_ENABLE", "EST_BIAS", "CAGE_ID", "FF_BANK", "PRV_ENABLE",
                "LAT_COMP", "HANDOFF_PHASE")
    assert set(THESIS_OVERRIDES) == set(switches)
    product, thesis = default_params(), default_params(**THESIS_OVERRIDES)
    assert all(product[name] == (0 if name == "FF_BANK" else 1) for name in switches)
    assert all(thesis[name] == 0 for name in switches)
