"""The parameter store's contract: MAVLink's 16-character param_id, inclusive ranges, whole numbers for
flags, refusals that keep the old value and say why, a Mapping, and an all-or-nothing TOML file."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from cagetrack.errors import CagetrackError, NonFiniteInputError, OutOfRangeError
from cagetrack.params import MAX_NAME_LEN, ParamSpec, ParamStore


def depth_spec(**kw) -> ParamSpec:
    args = {"name": "DEPTH_MAX_M", "unit": "m", "minimum": 1.0, "maximum": 200.0, "default": 20.0,
            "description": "deepest depth accepted"}
    args.update(kw)
    return ParamSpec(**args)


def store() -> ParamStore:
    return ParamStore([depth_spec(), ParamSpec("ES_BUMPLESS", "bool", 0, 1, 1, "bumpless handover", integer=True),
                       ParamSpec("SMC_GAIN", "-", 0.1, 5.0, 1.2801, "leading gain")])


def test_names_are_1_to_16_characters_as_mavlink_param_id():
    """MAVLink's param_id is char[16]: 16 characters are accepted, 17 and the empty name refused."""
    assert MAX_NAME_LEN == 16
    assert depth_spec(name="A" * 16).name == "A" * 16
    assert depth_spec(name="A").name == "A"
    for bad in ("A" * 17, ""):
        with pytest.raises(CagetrackError) as info:
            depth_spec(name=bad)
        assert str(info.value) == f"parameter name {bad!r} must be 1..16 printable ASCII chars"


def test_default_must_lie_in_the_inclusive_range():
    """A default at either bound is accepted; one outside is refused with the name and the default."""
    assert depth_spec(default=1.0).default == 1.0
    assert depth_spec(default=200.0).default == 200.0
    with pytest.raises(CagetrackError) as info:
        depth_spec(default=0.5)
    assert str(info.value) == "DEPTH_MAX_M: default 0.5 outside its range"
    with pytest.raises(CagetrackError):
        depth_spec(default=200.5)


def test_validate_accepts_both_bounds_and_returns_a_float():
    """Both bounds are inside an inclusive range; an int comes back as float."""
    spec = depth_spec()
    for value, want in ((1.0, 1.0), (200.0, 200.0), (7, 7.0)):
        got = spec.validate(value)
        assert got == want and type(got) is float


def test_validate_refuses_beyond_either_bound_with_unit_and_range():
    """Just outside either bound is refused with the value, its unit and the range."""
    spec = depth_spec()
    with pytest.raises(OutOfRangeError) as info:
        spec.validate(200.5)
    assert str(info.value) == "DEPTH_MAX_M: 200.5 m outside [1, 200]"
    with pytest.raises(OutOfRangeError) as info:
        spec.validate(0.999)
    assert str(info.value) == "DEPTH_MAX_M: 0.999 m outside [1, 200]"


def test_validate_refuses_non_numbers_and_non_finite_values():
    """Text that is no number and None are 'not a number'; NaN and inf are 'not finite'."""
    spec = depth_spec()
    for bad in ("deep", None):
        with pytest.raises(NonFiniteInputError) as info:
            spec.validate(bad)
        assert str(info.value) == f"DEPTH_MAX_M: {bad!r} is not a number"
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(NonFiniteInputError) as info:
            spec.validate(bad)
        assert str(info.value) == f"DEPTH_MAX_M: {bad} is not finite"


def test_flags_take_whole_numbers_only():
    """An integer parameter takes 0 and 1 but not 0.5 (with the reason); a real one takes 0.5."""
    flag = ParamSpec("ES_BUMPLESS", "bool", 0, 1, 1, "bumpless handover", integer=True)
    assert flag.validate(0) == 0.0 and flag.validate(1.0) == 1.0
    with pytest.raises(OutOfRangeError) as info:
        flag.validate(0.5)
    assert str(info.value) == "ES_BUMPLESS: 0.5 must be a whole number"
    assert ParamSpec("SMC_ETA", "rad", 0.0, 5.0, 1.0, "eta").validate(0.5) == 0.5


def test_store_starts_at_the_defaults_in_declaration_order():
    """A new store holds every default, iterates in declaration order and has one entry per spec."""
    s = store()
    assert list(s) == ["DEPTH_MAX_M", "ES_BUMPLESS", "SMC_GAIN"]
    assert len(s) == 3
    assert dict(s) == {"DEPTH_MAX_M": 20.0, "ES_BUMPLESS": 1, "SMC_GAIN": 1.2801}
    assert s.spec("SMC_GAIN").unit == "-"


def test_store_values_given_at_construction_are_validated():
    """Initial values are set through the same validation: good ones kept, a bad one refused."""
    s = ParamStore(store().specs.values(), {"SMC_GAIN": 0.4994})
    assert s["SMC_GAIN"] == 0.4994 and s["DEPTH_MAX_M"] == 20.0
    with pytest.raises(OutOfRangeError):
        ParamStore(store().specs.values(), {"SMC_GAIN": 9.0})


def test_a_name_declared_twice_is_refused():
    """Two specs of one name cannot both be the truth."""
    with pytest.raises(CagetrackError) as info:
        ParamStore([depth_spec(), depth_spec()])
    assert str(info.value) == "parameter DEPTH_MAX_M declared twice"


def test_set_returns_the_accepted_value_and_a_refusal_keeps_the_old_one():
    """set() stores and returns the float accepted; a refused value leaves the previous one."""
    s = store()
    assert s.set("DEPTH_MAX_M", 30) == 30.0 and s["DEPTH_MAX_M"] == 30.0
    with pytest.raises(OutOfRangeError):
        s.set("DEPTH_MAX_M", 300.0)
    with pytest.raises(NonFiniteInputError):
        s.set("DEPTH_MAX_M", math.nan)
    assert s["DEPTH_MAX_M"] == 30.0


def test_unknown_names_are_refused_with_the_nearest_and_the_known_ones():
    """A misspelt name suggests the nearest known one and lists all; a name like none of them has no hint."""
    s = store()
    with pytest.raises(CagetrackError) as info:
        s["DEPTH_MAX"]
    assert str(info.value) == ("unknown parameter 'DEPTH_MAX'; did you mean DEPTH_MAX_M? "
                               "(known: DEPTH_MAX_M, ES_BUMPLESS, SMC_GAIN)")
    with pytest.raises(CagetrackError) as info:
        s.set("QQQQ", 1.0)
    assert str(info.value) == "unknown parameter 'QQQQ' (known: DEPTH_MAX_M, ES_BUMPLESS, SMC_GAIN)"


def test_membership_follows_the_declarations():
    """``name in store`` is True for a declared name and False for any other (the Mapping contract)."""
    s = store()
    assert "SMC_GAIN" in s
    assert "NOPE" not in s


def test_copy_is_independent():
    """A copy holds the same values; setting one leaves the other as it was."""
    s = store()
    s.set("SMC_GAIN", 2.0)
    c = s.copy()
    assert dict(c) == dict(s) and c.specs == s.specs
    c.set("SMC_GAIN", 3.0)
    assert s["SMC_GAIN"] == 2.0 and c["SMC_GAIN"] == 3.0


def test_toml_lists_every_value_with_unit_and_meaning_and_reads_back(tmp_path: Path):
    """to_toml writes a [params] table, one 'NAME = value  # unit: description' line each, that load_toml (and
    tomllib) read back to the same values."""
    s = store()
    s.set("SMC_GAIN", 0.4994)
    text = s.to_toml()
    assert text == ("[params]\n"
                    "DEPTH_MAX_M = 20.0  # m: deepest depth accepted\n"
                    "ES_BUMPLESS = 1  # bool: bumpless handover\n"
                    "SMC_GAIN = 0.4994  # -: leading gain\n")
    assert tomllib.loads(text)["params"] == dict(s)
    path = tmp_path / "p.toml"
    path.write_text(text)
    fresh = store()
    assert fresh.load_toml(path) == ["DEPTH_MAX_M", "ES_BUMPLESS", "SMC_GAIN"]
    assert dict(fresh) == dict(s)


def test_load_toml_is_all_or_nothing(tmp_path: Path):
    """One bad value in the file refuses the whole file: the good values before it are not set either."""
    path = tmp_path / "p.toml"
    path.write_text("[params]\nSMC_GAIN = 2.0\nDEPTH_MAX_M = 500.0\n")
    s = store()
    with pytest.raises(OutOfRangeError):
        s.load_toml(path)
    assert s["SMC_GAIN"] == 1.2801 and s["DEPTH_MAX_M"] == 20.0
    path.write_text("[params]\nSMC_GAIN = 2.0\nNOPE = 1\n")
    with pytest.raises(CagetrackError, match="unknown parameter 'NOPE'"):
        s.load_toml(path)
    assert s["SMC_GAIN"] == 1.2801


def test_load_toml_sets_only_what_the_file_names(tmp_path: Path):
    """A file naming one parameter sets that one; a file without a [params] table sets nothing."""
    path = tmp_path / "p.toml"
    path.write_text("[params]\nSMC_GAIN = 2.5\n")
    s = store()
    assert s.load_toml(str(path)) == ["SMC_GAIN"]
    assert s["SMC_GAIN"] == 2.5 and s["DEPTH_MAX_M"] == 20.0
    path.write_text("[other]\nSMC_GAIN = 3.0\n")
    assert s.load_toml(path) == [] and s["SMC_GAIN"] == 2.5


def test_load_toml_refuses_a_missing_or_broken_file(tmp_path: Path):
    """A missing file and a file that is not TOML are refused with the path in the reason."""
    s = store()
    missing = tmp_path / "none.toml"
    with pytest.raises(CagetrackError) as info:
        s.load_toml(missing)
    assert str(info.value) == f"parameter file not found: {missing}"
    broken = tmp_path / "broken.toml"
    broken.write_text("[params\nSMC_GAIN = = 2\n")
    with pytest.raises(CagetrackError) as info:
        s.load_toml(broken)
    assert str(info.value).startswith(f"cannot parse {broken}: ")
    assert isinstance(info.value.__cause__, tomllib.TOMLDecodeError)
