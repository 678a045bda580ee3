"""A scenario's ``[control] controller`` selects the vehicle's parameter preset; its [params] apply on top."""

from __future__ import annotations

from pathlib import Path

import pytest

from cagetrack.errors import CagetrackError
from cagetrack.scenario import load_scenario
from vehicle_agent.params import AT_SEA_SPECS
from vehicle_agent.step import core_for


def _scenario(tmp_path: Path, control: str, params: str = "") -> Path:
    path = tmp_path / "s.toml"
    path.write_text(f"[scenario]\nduration_s = 1.0\n[control]\n{control}\n[params]\n{params}\n")
    return path


def test_thesis_controller_turns_every_capability_and_option_off(tmp_path: Path) -> None:
    """controller = "thesis" flies TRK_LAW 0 with every at-sea capability, anti-windup and bumpless off."""
    p = core_for(load_scenario(_scenario(tmp_path, 'controller = "thesis"'))).ctx.params
    assert p["TRK_LAW"] == 0 and p["ES_ANTIWINDUP"] == 0 and p["ES_BUMPLESS"] == 0
    assert all(p[s.name] == 0 for s in AT_SEA_SPECS if s.name not in ("TRK_LAW", "CAGE_NFREQ", "FF_BANK_N"))


def test_product_is_the_default_and_params_apply_on_top_of_a_preset(tmp_path: Path) -> None:
    """No controller key flies the product's defaults; a [params] entry overrides the thesis preset's value."""
    product = core_for(load_scenario(_scenario(tmp_path, 'mode = "mission"'))).ctx.params
    assert product["TRK_LAW"] == 1 and product["EST_ENABLE"] == 1
    mixed = core_for(load_scenario(_scenario(tmp_path, 'controller = "thesis"', "ES_ANTIWINDUP = 1"))).ctx.params
    assert mixed["TRK_LAW"] == 0 and mixed["ES_ANTIWINDUP"] == 1


def test_the_bundled_thesis_scenarios_fly_the_thesis_controller() -> None:
    """Every fig*, sea-trial, options-* and identification scenario names controller = "thesis"."""
    for name in ("fig03", "fig10", "fig12", "fig13", "fig14", "fig15", "fig16", "sea-trial", "options-fig10",
                 "options-sea-trial", "ident-excitation"):
        assert load_scenario(name).controller == "thesis", name


def test_unknown_controller_is_refused_naming_the_choices(tmp_path: Path) -> None:
    """A controller name the vehicle does not have is refused with the known ones listed."""
    with pytest.raises(CagetrackError, match="product"):
        load_scenario(_scenario(tmp_path, 'controller = "pid"'))
