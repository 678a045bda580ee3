"""Fly, identify, redesign, fly again: a vehicle 20 % away from ARIES (issue 6)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from cagetrack import ident
from cagetrack.app.simulate import run_scenario
from cagetrack.scenario import SCENARIO_DIR, load_scenario
from cagetrack.vehicle import load_coefficients, save_coefficients

ARIES = load_coefficients("aries")
#: The changed vehicle: each identified coefficient 20 % away from ARIES (a heavier,
#: draggier payload section: more heave and pitch damping, less lift coupling).
CHANGED = ARIES.replace(name="ARIES changed payload", Zw=1.2 * ARIES.Zw, Zq=0.8 * ARIES.Zq,
                        Mw=1.2 * ARIES.Mw, Mq=0.8 * ARIES.Mq)


@pytest.fixture(scope="module")
def identified(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, ident.Identification]:
    tmp = tmp_path_factory.mktemp("redesign")
    truth = tmp / "changed.toml"
    save_coefficients(CHANGED, truth, source="test: ARIES with Zw, Zq, Mw, Mq moved 20 %")
    sc = dataclasses.replace(load_scenario("ident-excitation"), truth=str(truth))
    trace_csv = tmp / "excitation.csv"
    run_scenario(sc).write_csv(trace_csv)
    result = ident.identify(ident.read_run_log(trace_csv), ARIES, window_s=(10.0, None),
                            name="changed, identified")
    design = tmp / "identified.toml"
    save_coefficients(result.coefficients, design, source="test")
    return truth, design, result


def _sea_trial(tmp: Path, truth: Path, design: Path) -> Path:
    text = (SCENARIO_DIR / "sea-trial.toml").read_text()
    text = text.replace("[vehicle]\n", f'[vehicle]\ntruth = "{truth}"\ndesign = "{design}"\n', 1)
    path = tmp / "sea-trial-changed.toml"
    path.write_text(text)
    return path


def test_identification_of_the_changed_vehicle_finds_its_pitch_damping(identified) -> None:
    """From a noisy 30 min excitation run, Mq (which the design model uses) is within 2 % of the truth."""
    _, _, result = identified
    assert result.output_error.Mq == pytest.approx(CHANGED.Mq, rel=0.02)
    assert result.output_error.Mq == pytest.approx(CHANGED.Mq, abs=3 * result.output_error.std_error["Mq"])
    # and it moved away from the base values it started from
    assert abs(result.output_error.Mq - ARIES.Mq) > 0.15 * abs(ARIES.Mq)


def test_redesigned_controller_tracks_the_cage_on_the_changed_vehicle(identified, tmp_path: Path) -> None:
    """Sea trial, changed vehicle, identified design: |e| < 1 cm within 30 s of the handoff, RMS < 1 cm."""
    truth, design, _ = identified
    trace = run_scenario(_sea_trial(tmp_path, truth, design))
    m = trace.metrics()
    assert m.handoff_s == pytest.approx(40.0)
    assert m.settle_after_handoff_s is not None and m.settle_after_handoff_s < 30.0
    assert m.rms_last40_m < 0.01
    assert m.peak_last40_m < 0.01


def test_identified_design_beats_the_unidentified_one(identified, tmp_path: Path) -> None:
    """On the changed vehicle the identified design leaves a 10x smaller residual than ARIES's design."""
    truth, design, _ = identified
    tuned = run_scenario(_sea_trial(tmp_path, truth, design)).metrics()
    aries_file = SCENARIO_DIR.parent / "aries.toml"
    untuned = run_scenario(_sea_trial(tmp_path, truth, aries_file)).metrics()
    assert tuned.rms_last40_m < 0.1 * untuned.rms_last40_m
