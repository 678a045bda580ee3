"""ParamRule and the ParamStore hook: rules between parameters checked on set, update and load, all-or-nothing."""

from __future__ import annotations

import pytest

from cagetrack.errors import CagetrackError, OutOfRangeError
from cagetrack.params import ParamRule, ParamSpec, ParamStore

SPECS = (
    ParamSpec("LO_M", "m", 0.0, 50.0, 0.0, "shallowest"),
    ParamSpec("HI_M", "m", 1.0, 200.0, 20.0, "deepest"),
    ParamSpec("TARGET_M", "m", 0.0, 200.0, 3.0, "a target inside [LO_M, HI_M]"),
)
RULES = (
    ParamRule("LO_M", "HI_M", strict=True, why="empty window"),
    ParamRule("LO_M", "TARGET_M", when=("TARGET_M",)),
    ParamRule("TARGET_M", "HI_M", when=("TARGET_M",)),
)


def store(**values: float) -> ParamStore:
    return ParamStore(SPECS, values, RULES)


def test_set_breaking_a_rule_is_refused_with_both_values_and_keeps_the_old():
    """LO_M 30 above HI_M 20 is refused naming both values, units and why; LO_M stays 0."""
    s = store()
    with pytest.raises(OutOfRangeError) as info:
        s.set("LO_M", 30.0)
    assert str(info.value) == "LO_M 30 m must be below HI_M 20 m: empty window"
    assert s["LO_M"] == 0.0


def test_strict_rule_refuses_equality_and_the_other_side_too():
    """A strict rule refuses LO_M == HI_M, and lowering HI_M to LO_M is refused as raising LO_M is."""
    s = store(LO_M=5.0)
    with pytest.raises(OutOfRangeError, match="must be below"):
        s.set("LO_M", 20.0)
    with pytest.raises(OutOfRangeError, match="LO_M 5 m must be below HI_M 5 m"):
        s.set("HI_M", 5.0)
    assert (s["LO_M"], s["HI_M"]) == (5.0, 20.0)


def test_a_target_rule_is_checked_when_the_target_changes_not_the_limits():
    """TARGET_M outside the window is refused; tightening the window past TARGET_M is accepted."""
    s = store()
    with pytest.raises(OutOfRangeError, match="TARGET_M 25 m must be at most HI_M 20 m"):
        s.set("TARGET_M", 25.0)
    assert s.set("HI_M", 2.0) == 2.0 and s["TARGET_M"] == 3.0
    assert s.set("TARGET_M", 2.0) == 2.0  # at the limit: not strict


def test_values_given_together_are_one_change_in_any_order():
    """Moving the window to [30, 50] with the target at 40 is accepted in one update whatever the order,
    though each value alone would break a rule against the old ones."""
    for order in (("LO_M", "HI_M", "TARGET_M"), ("TARGET_M", "HI_M", "LO_M")):
        values = {"LO_M": 30.0, "HI_M": 50.0, "TARGET_M": 40.0}
        s = store(**{k: values[k] for k in order})
        assert (s["LO_M"], s["HI_M"], s["TARGET_M"]) == (30.0, 50.0, 40.0)
    with pytest.raises(OutOfRangeError):
        store(LO_M=30.0)  # alone, against HI_M 20


def test_update_is_all_or_nothing():
    """An update whose values together break a rule changes nothing, not even the values that were fine."""
    s = store()
    with pytest.raises(OutOfRangeError, match="LO_M 25 m must be below HI_M 20 m"):
        s.update({"TARGET_M": 4.0, "LO_M": 25.0})
    assert dict(s) == {"LO_M": 0.0, "HI_M": 20.0, "TARGET_M": 3.0}


def test_load_toml_checks_the_rules_on_the_whole_table(tmp_path):
    """A [params] file breaking a rule is refused naming the file, nothing set; one that moves the window loads."""
    bad = tmp_path / "bad.toml"
    bad.write_text("[params]\nTARGET_M = 4.0\nLO_M = 30.0\n")
    s = store()
    with pytest.raises(OutOfRangeError, match=r"bad.toml: LO_M 30 m must be below HI_M 20 m"):
        s.load_toml(bad)
    assert dict(s) == {"LO_M": 0.0, "HI_M": 20.0, "TARGET_M": 3.0}
    good = tmp_path / "good.toml"
    good.write_text("[params]\nLO_M = 30.0\nTARGET_M = 40.0\nHI_M = 50.0\n")
    assert s.load_toml(good) == ["LO_M", "TARGET_M", "HI_M"]
    assert dict(s) == {"LO_M": 30.0, "HI_M": 50.0, "TARGET_M": 40.0}


def test_copy_keeps_the_rules():
    """A copy refuses what the original refuses."""
    c = store().copy()
    with pytest.raises(OutOfRangeError):
        c.set("LO_M", 30.0)


def test_a_rule_on_an_undeclared_name_is_a_declaration_error():
    """A rule naming a parameter that is not declared is refused when the store is made."""
    with pytest.raises(CagetrackError, match="unknown parameter 'NOPE'"):
        ParamStore(SPECS, None, (ParamRule("LO_M", "NOPE"),))
