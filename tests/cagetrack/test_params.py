"""ParamStore edge cases: inclusive bounds, integer enums, all-or-nothing loads, names, unknown names."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cagetrack import messages as mm
from cagetrack.errors import CagetrackError, NonFiniteInputError, OutOfRangeError
from cagetrack.params import MAX_NAME_LEN, ParamSpec, ParamStore
from vehicle_agent.params import SPECS, default_params

SPEC_IDS = [s.name for s in SPECS]


@pytest.mark.parametrize("spec", SPECS, ids=SPEC_IDS)
def test_declared_bounds_are_accepted(spec):
    """A value exactly at a parameter's minimum or maximum is accepted and stored as given."""
    store = default_params(DEPTH_MAX_M=200.0)  # the widest depth window: every bound alone keeps the RULES
    for bound in (spec.minimum, spec.maximum):
        assert store.set(spec.name, bound) == bound
        assert store[spec.name] == bound


@pytest.mark.parametrize("spec", SPECS, ids=SPEC_IDS)
def test_just_outside_the_bounds_is_refused(spec):
    """A value a little beyond either bound is refused and the old value stays."""
    store = default_params()
    below = spec.minimum - 1e-3 * max(1.0, abs(spec.minimum))
    above = spec.maximum + 1e-3 * max(1.0, abs(spec.maximum))
    for beyond in (below, above):
        with pytest.raises(OutOfRangeError, match=spec.name):
            store.set(spec.name, beyond)
        assert store[spec.name] == spec.default


# The bounds a ground station sends as float32 (PARAM_SET's param_value) that round outward:
# 0.6 -> 0.6000000238, 0.01 -> 0.0099999998, ... Only these are affected.
OUTWARD = [(s.name, b) for s in SPECS for b in (s.minimum, s.maximum)
           if (b == s.minimum and float(np.float32(b)) < b) or (b == s.maximum and float(np.float32(b)) > b)]


def _param_set_value(name: str, value: float) -> float:
    """``value`` as the vehicle decodes it from a PARAM_SET packed by pymavlink (float32 on the wire)."""
    mav = mm.new_mav(mm.GCS_SYSID, mm.GCS_COMPID)
    buf = mm.mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, mm.mavlink.MAV_PARAM_TYPE_REAL32).pack(mav)
    return float(mm.new_mav(1, 1).parse_char(buf).param_value)


def test_outward_rounding_bounds_exist():
    """PLANES_LIM_RAD's 0.6 maximum and SMC_PHI's 0.01 minimum are among the bounds float32 rounds outward."""
    assert ("PLANES_LIM_RAD", 0.6) in OUTWARD and ("SMC_PHI", 0.01) in OUTWARD


@pytest.mark.parametrize("name, bound", OUTWARD, ids=[f"{n}={b:g}" for n, b in OUTWARD])
def test_bound_sent_over_mavlink_is_accepted(name, bound):
    """A declared bound sent by PARAM_SET (float32) is accepted, stored inside the declared range."""
    store = default_params()
    wire = _param_set_value(name, bound)
    assert wire != bound  # the premise: float32 moved it outside
    store.set(name, wire)
    spec = store.spec(name)
    assert store[name] == pytest.approx(bound, rel=1e-6)
    assert spec.minimum <= store[name] <= spec.maximum


@pytest.mark.parametrize("name, good, bad", [
    ("ES_ANTIWINDUP", (0, 1, 0.0, 1.0), (0.5, 0.999, 2, -1)),
    ("ES_BUMPLESS", (0, 1), (0.5, 2)),
    ("ES_POLE_SET", (0, 1, 2, 2.0), (0.5, 1.5, 3, -1)),
])
def test_integer_enums(name, good, bad):
    """Integer parameters take their whole values in range and refuse fractions and values past the choices."""
    store = default_params()
    for v in good:
        assert store.set(name, v) == v
    last = store[name]
    for v in bad:
        with pytest.raises(OutOfRangeError, match=name):
            store.set(name, v)
        assert store[name] == last


def test_pole_set_index_names_a_choice():
    """ES_POLE_SET declares one choice per value of its range."""
    spec = default_params().spec("ES_POLE_SET")
    assert spec.integer and len(spec.choices) == spec.maximum - spec.minimum + 1


@pytest.mark.parametrize("value, error", [(math.nan, NonFiniteInputError), (math.inf, NonFiniteInputError),
                                          (-math.inf, NonFiniteInputError), ("abc", NonFiniteInputError),
                                          (None, NonFiniteInputError)])
def test_non_numbers_refused(value, error):
    """NaN, infinities and non-numbers are refused as non-finite and the old value stays."""
    store = default_params()
    with pytest.raises(error):
        store.set("ES_GATE_M", value)
    assert store["ES_GATE_M"] == 1.0


def _write(tmp_path, body: str):
    p = tmp_path / "params.toml"
    p.write_text("[params]\n" + body)
    return p


@pytest.mark.parametrize("bad", ["PLANES_LIM_RAD = 5.0", "ES_ANTIWINDUP = 0.5", "NOT_A_PARAM = 1.0",
                                 'ES_GATE_M = "wide"', "SMC_ETA = nan"])
def test_load_with_one_bad_entry_changes_nothing(tmp_path, bad):
    """A params file with good entries and one bad one is refused whole: every value stays as it was."""
    store = default_params()
    before = dict(store)
    path = _write(tmp_path, f"ES_GATE_M = 0.5\nCAGE_PERIOD_S = 30.0\n{bad}\nHANDOFF_S = 10.0\n")
    with pytest.raises(CagetrackError):
        store.load_toml(path)
    assert dict(store) == before


def test_load_sets_every_entry(tmp_path):
    """A good params file sets each of its entries and names them."""
    store = default_params()
    names = store.load_toml(_write(tmp_path, "ES_GATE_M = 0.5\nES_POLE_SET = 1\nPLANES_LIM_RAD = 0.6\n"))
    assert sorted(names) == ["ES_GATE_M", "ES_POLE_SET", "PLANES_LIM_RAD"]
    assert (store["ES_GATE_M"], store["ES_POLE_SET"], store["PLANES_LIM_RAD"]) == (0.5, 1, 0.6)


def test_to_toml_round_trips(tmp_path):
    """A store written with to_toml and loaded into a fresh store gives the same values."""
    store = default_params(ES_GATE_M=0.25, ES_POLE_SET=1, SMC_PHI=0.01)
    path = tmp_path / "p.toml"
    path.write_text(store.to_toml())
    fresh = default_params()
    fresh.load_toml(path)
    assert dict(fresh) == dict(store)


def test_load_refuses_missing_or_broken_files(tmp_path):
    """A missing file or one that is not TOML is refused naming it, and nothing changes."""
    store = default_params()
    before = dict(store)
    with pytest.raises(CagetrackError, match="not found"):
        store.load_toml(tmp_path / "nope.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[params\nES_GATE_M = 0.5\n")
    with pytest.raises(CagetrackError, match="broken.toml"):
        store.load_toml(broken)
    assert dict(store) == before


def test_name_length_is_mavlink_param_id():
    """Names of 1 to 16 characters are declared; an empty or a 17-character name is refused."""
    assert MAX_NAME_LEN == 16
    ParamSpec("A" * 16, "-", 0.0, 1.0, 0.0, "fits param_id")
    for name in ("", "A" * 17):
        with pytest.raises(CagetrackError, match="1..16"):
            ParamSpec(name, "-", 0.0, 1.0, 0.0, "too long or empty")


@pytest.mark.parametrize("spec", SPECS, ids=SPEC_IDS)
def test_every_name_round_trips_through_param_value(spec):
    """Every declared name comes back whole from a PARAM_VALUE packed and parsed by pymavlink."""
    buf = mm.param_value_msg(spec.name, spec.default, 0, len(SPECS)).pack(mm.new_mav(1, 1))
    assert mm.param_id(mm.new_mav(255, 190).parse_char(buf)) == spec.name


def test_unknown_names_refused_with_a_hint():
    """Reading or setting an unknown name is refused naming it and the closest known name; nothing is added."""
    store = default_params()
    n = len(store)
    with pytest.raises(CagetrackError, match="unknown parameter 'ES_GATE'.*did you mean ES_GATE_M"):
        store.set("ES_GATE", 0.5)
    with pytest.raises(CagetrackError, match="unknown parameter 'XYZZY'"):
        store["XYZZY"]
    assert len(store) == n and list(store) == [s.name for s in SPECS] and store["ES_GATE_M"] == 1.0


def test_unknown_name_is_not_in_the_store():
    """An unknown name is simply not in the store: ``in`` says False and ``get`` gives the default."""
    store = default_params()
    assert "ES_GATE_M" in store
    assert "ES_GATE" not in store
    assert store.get("ES_GATE", -1.0) == -1.0


def test_store_refuses_duplicates_and_bad_defaults():
    """Declaring a name twice, or a default outside its range, is refused."""
    spec = ParamSpec("X", "-", 0.0, 1.0, 0.5, "x")
    with pytest.raises(CagetrackError, match="declared twice"):
        ParamStore([spec, spec])
    with pytest.raises(CagetrackError, match="outside its range"):
        ParamSpec("Y", "-", 0.0, 1.0, 2.0, "y")


def test_copy_is_independent():
    """A copy's values change without touching the original."""
    store = default_params()
    other = store.copy()
    other.set("ES_GATE_M", 0.5)
    assert store["ES_GATE_M"] == 1.0 and other["ES_GATE_M"] == 0.5
