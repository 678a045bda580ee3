"""Property-based tests of the parameter table: cagetrack.params (ParamSpec, ParamStore) on the vehicle's SPECS."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cagetrack import messages as mm
from cagetrack.errors import CagetrackError, NonFiniteInputError
from cagetrack.params import MAX_NAME_LEN, ParamSpec
from tests.toml_text import toml
from vehicle_agent.params import SPECS, default_params

FAST = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                        HealthCheck.function_scoped_fixture])
NAMES = [s.name for s in SPECS]
SPEC = {s.name: s for s in SPECS}


def f32(x: float) -> float:
    """``x`` as a MAVLink float carries it (what PARAM_SET delivers); beyond float32, +-inf."""
    with np.errstate(over="ignore"):
        return float(np.float32(x))


def near_bounds(spec: ParamSpec) -> st.SearchStrategy[float]:
    """Values at and around a spec's bounds: the bound, its float32 rounding, one ulp either side of both."""
    edges = []
    for b in (spec.minimum, spec.maximum):
        for v in (float(b), f32(b)):
            edges += [v, math.nextafter(v, -math.inf), math.nextafter(v, math.inf),
                      f32(math.nextafter(np.float32(v), np.float32(-math.inf))),
                      f32(math.nextafter(np.float32(v), np.float32(math.inf)))]
    return st.sampled_from(edges)


def any_value(spec: ParamSpec) -> st.SearchStrategy[object]:
    """Anything a caller or a file could hand ``set``: floats of every kind, huge integers, non-numbers."""
    span = spec.maximum - spec.minimum
    return st.one_of(
        near_bounds(spec),
        st.floats(spec.minimum - span, spec.maximum + span),
        st.floats(spec.minimum, spec.maximum).map(f32),
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-(10**400), 10**400),
        st.integers(int(spec.minimum) - 2, int(spec.maximum) + 2),
        st.booleans(), st.none(), st.text(max_size=5), st.lists(st.integers(), max_size=2),
    )


spec_and_value = st.sampled_from(NAMES).flatmap(lambda n: st.tuples(st.just(n), any_value(SPEC[n])))


@FAST
@given(nv=spec_and_value)
def test_set_stores_a_value_within_bounds_or_refuses_and_changes_nothing(nv: tuple[str, object]):
    """Any value for any declared parameter: set() stores a value inside the declared inclusive bounds (whole for
    an integer parameter) that goes on the wire as the value given, or raises a CagetrackError and changes nothing."""
    name, value = nv
    spec = SPEC[name]
    store = default_params()
    before = dict(store)
    try:
        accepted = store.set(name, value)
    except CagetrackError:
        assert dict(store) == before
        return
    assert store[name] == accepted
    assert spec.minimum <= accepted <= spec.maximum
    assert not spec.integer or accepted == round(accepted)
    assert f32(accepted) == f32(float(value))  # the PARAM_VALUE answer equals the PARAM_SET sent
    assert {k: v for k, v in store.items() if k != name} == {k: v for k, v in before.items() if k != name}


@FAST
@given(nv=spec_and_value)
def test_set_accepts_every_value_inside_the_bounds_and_refuses_every_value_outside(nv: tuple[str, object]):
    """Any finite number: one inside the declared bounds (whole, for an integer parameter) is stored exactly, and
    one that is beyond a bound even as float32 (not the bound's own rounding) is refused with a domain error."""
    name, value = nv
    spec = SPEC[name]
    if isinstance(value, bool) or not isinstance(value, int | float):
        return
    store = default_params(DEPTH_MAX_M=200.0)  # the widest depth window: a bound alone keeps the RULES
    if isinstance(value, int) and abs(value) > 2**1000:  # beyond any float: far outside every range
        with pytest.raises(CagetrackError):
            store.set(name, value)
        return
    if not math.isfinite(value):
        return
    whole = not spec.integer or value == round(value)
    if spec.minimum <= value <= spec.maximum and whole:
        assert store.set(name, value) == value and store[name] == value
    elif f32(value) < f32(spec.minimum) or f32(value) > f32(spec.maximum) or not whole:
        with pytest.raises(CagetrackError):
            store.set(name, value)


@FAST
@given(name=st.sampled_from(NAMES), x=st.floats(0.0, 1.0))
def test_every_value_a_param_set_can_carry_for_the_declared_range_is_accepted(name: str, x: float):
    """Any number in a parameter's declared range, sent as a ground station sends it (PARAM_SET, float32), is
    accepted: the declared bounds too (PLANES_LIM_RAD = 0.6 and SMC_PHI = 0.01 were refused at their own bounds)."""
    spec = SPEC[name]
    value = spec.minimum + x * (spec.maximum - spec.minimum)
    if spec.integer:
        value = float(round(value))
    for v in (value, spec.minimum, spec.maximum):
        store = default_params(DEPTH_MAX_M=200.0)  # the widest depth window: a bound alone keeps the RULES
        assert f32(store.set(name, f32(v))) == f32(v)


def test_every_default_round_trips_through_the_wire():
    """A ground station that reads every parameter (PARAM_VALUE, float32) and writes it back is refused nothing."""
    store = default_params()
    for name in store:
        sent = mm.param_value_msg(name, store[name], 0, len(store)).param_value
        assert f32(store.set(name, f32(sent))) == f32(sent)


@FAST
@given(name=st.one_of(st.text(max_size=24), st.sampled_from(NAMES).flatmap(lambda n: st.sampled_from(
    [n.lower(), n[:-1], n + "X", n.replace("_", ""), n[1:], n + " ", n + "_" + n]))), value=st.floats(0, 1))
def test_unknown_names_are_refused_and_change_nothing(name: str, value: float):
    """Any name that is not declared (longer than MAVLink's 16 chars among them) is refused by set() and by
    reading, with a CagetrackError, and the store is unchanged."""
    store = default_params()
    before = dict(store)
    if name in store.specs:
        return
    with pytest.raises(CagetrackError):
        store.set(name, value)
    with pytest.raises(CagetrackError):
        store[name]  # noqa: B018
    assert dict(store) == before


@FAST
@given(name=st.text(max_size=20))
def test_a_declared_name_fits_mavlink_param_id(name: str):
    """Any name: ParamSpec accepts it only if it fits MAVLink's param_id (1..16 printable ASCII characters), and
    then the name survives PARAM_VALUE -> param_id unchanged; otherwise a CagetrackError."""
    fits = 0 < len(name) <= MAX_NAME_LEN and name.isascii() and name.isprintable()
    if not fits:
        with pytest.raises(CagetrackError):
            ParamSpec(name, "-", 0.0, 1.0, 0.5, "generated")
        return
    spec = ParamSpec(name, "-", 0.0, 1.0, 0.5, "generated")
    enc = mm.new_mav(1, 1)
    out = mm.param_value_msg(spec.name, 0.5, 0, 1)
    (back,) = mm.new_mav(255, 190).parse_buffer(bytes(out.pack(enc)))
    assert mm.param_id(back) == spec.name


# --- parameter files -------------------------------------------------------------------------

toml_int = st.integers(-(2**63), 2**63 - 1)
file_name = st.one_of(st.sampled_from(NAMES), st.sampled_from(["PLANES_LIM", "SMC_PH", "planes_lim_rad",
                                                                  "ES_POLE_SET_X", "A" * 17]))
entry = file_name.flatmap(lambda n: st.tuples(st.just(n), any_value(SPEC.get(n, SPECS[0])).filter(
    lambda v: v is not None and (not isinstance(v, int) or -(2**63) <= v < 2**63))))


@settings(FAST, max_examples=60)
@given(entries=st.lists(entry, max_size=6, unique_by=lambda e: e[0]))
def test_loading_a_parameter_file_is_all_or_nothing(tmp_path_factory, entries: list):
    """Any [params] table: load_toml sets exactly what set() would accept entry by entry, or, if any entry is
    refused, raises a CagetrackError naming the file and leaves the whole store unchanged."""
    path = Path(tmp_path_factory.mktemp("params")) / "p.toml"
    path.write_text("[params]\n" + "".join(f"{json.dumps(n)} = {toml(v)}\n" for n, v in entries))
    store = default_params()
    before = dict(store)
    expected = default_params()
    try:
        for n, v in entries:
            expected.set(n, v)
    except CagetrackError:
        with pytest.raises(CagetrackError, match="p.toml"):
            store.load_toml(path)
        assert dict(store) == before
        return
    assert store.load_toml(path) == [n for n, _ in entries]
    assert dict(store) == dict(expected)


@FAST
@given(content=st.one_of(
    st.binary(max_size=60),
    st.sampled_from(["params = 3\n", "params = [1, 2]\n", "params = \"x\"\n", "[params]\nSMC_PHI = {a = 1}\n",
                     "[params.SMC_PHI]\nx = 1\n", "[params]\nSMC_PHI = 0.5\nSMC_PHI = 0.6\n", "[params\n"]),
    st.text(max_size=60).map(lambda t: "[params]\n" + t)))
def test_any_parameter_file_loads_or_is_refused_naming_the_file(tmp_path_factory, content: bytes | str):
    """Any file content (bytes that are not UTF-8, TOML that is not a table of numbers): load_toml either loads
    it or raises a CagetrackError naming the file, never another exception, and a refused file changes nothing."""
    path = Path(tmp_path_factory.mktemp("params")) / "p.toml"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    store = default_params()
    before = dict(store)
    try:
        store.load_toml(path)
    except CagetrackError as exc:
        assert "p.toml" in str(exc)
        assert dict(store) == before


@FAST
@given(overrides=st.dictionaries(file_name, st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                                                       st.integers(-(10**30), 10**30)), max_size=4))
def test_default_params_with_any_overrides_is_valid_or_refused(overrides: dict):
    """default_params(**overrides) for any names and numbers: a store whose every value is within its declared
    bounds, or a CagetrackError (NonFiniteInputError for NaN/inf), never another exception."""
    try:
        store = default_params(**overrides)
    except NonFiniteInputError:
        assert any(isinstance(v, float) and not math.isfinite(v) for v in overrides.values())
        return
    except CagetrackError:
        return
    for name, value in store.items():
        assert SPEC[name].minimum <= value <= SPEC[name].maximum
