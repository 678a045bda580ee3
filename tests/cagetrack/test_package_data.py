"""Bundled scenarios and missions are package data of cagetrack, found by name from any directory."""

from __future__ import annotations

from pathlib import Path

import pytest

import cagetrack
from cagetrack.errors import CagetrackError
from cagetrack.mission import MISSION_DIR, find_mission
from cagetrack.mission import read_wpl as load_mission_file
from cagetrack.scenario import SCENARIO_DIR, find_scenario, list_scenarios, load_scenario

PACKAGE = Path(cagetrack.__file__).resolve().parent


def test_bundled_files_live_inside_the_package():
    """The scenario and mission folders are cagetrack/data/..., not folders beside the source tree."""
    assert SCENARIO_DIR.resolve() == PACKAGE / "data" / "scenarios"
    assert MISSION_DIR.resolve() == PACKAGE / "data" / "missions"
    names = {p.stem for p in list_scenarios()}
    assert {"sea-trial", "fig10", "ident-excitation"} <= names
    assert all(p.parent == SCENARIO_DIR for p in list_scenarios())


def test_scenario_by_name_from_another_directory(tmp_path, monkeypatch):
    """`find_scenario("sea-trial")` finds the bundled file when the working directory is elsewhere."""
    monkeypatch.chdir(tmp_path)
    assert find_scenario("sea-trial") == SCENARIO_DIR / "sea-trial.toml"
    assert load_scenario("sea-trial").name == "sea-trial"
    with pytest.raises(CagetrackError, match="sea-trial"):
        find_scenario("fig99")


def test_relative_coefficient_reference_resolves_beside_the_scenario(tmp_path, monkeypatch):
    """`[vehicle] design = "x.toml"` is read from the scenario's folder, not the working directory."""
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "design.toml").write_text((PACKAGE / "data" / "aries.toml").read_text())
    text = (SCENARIO_DIR / "sea-trial.toml").read_text()
    (folder / "s.toml").write_text(text.replace("[vehicle]\n", '[vehicle]\ndesign = "design.toml"\n', 1))
    monkeypatch.chdir(tmp_path)
    sc = load_scenario(folder / "s.toml")
    assert Path(sc.design) == (folder / "design.toml").resolve()
    assert sc.truth == "aries"


def test_mission_by_name_or_path(tmp_path, monkeypatch):
    """A bundled mission by name, a file by path; an unknown name reaches the reader's "not found" error."""
    monkeypatch.chdir(tmp_path)
    assert find_mission("sea-trial") == MISSION_DIR / "sea-trial.waypoints"
    assert len(load_mission_file(find_mission("sea-trial"))) == 3
    own = tmp_path / "own.waypoints"
    own.write_text((MISSION_DIR / "sea-trial.waypoints").read_text())
    assert find_mission(own) == own
    assert find_mission("own.waypoints") == Path("own.waypoints")
    with pytest.raises(CagetrackError, match="mission file not found: nope"):
        load_mission_file(find_mission("nope"))
