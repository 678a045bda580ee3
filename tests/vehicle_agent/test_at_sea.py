"""The product controller at sea (issue 13, build item 2), judged on the in-process sim's truth trace (true depth
against the true cage), beside the thesis's controller on the same runs; and the thesis path unchanged."""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from cagetrack import trace
from cagetrack.app.simulate import Trace, run_scenario
from cagetrack.cage import CageMotion
from cagetrack.scenario import Scenario, load_scenario
from vehicle_agent.cage_target import CageSetpoint
from vehicle_agent.context import AtSea, SensorSample
from vehicle_agent.controllers.product import ProductController
from vehicle_agent.step import StepRunner, core_for


def fly(tmp_path: Path, controller: str | None, cage: str = "amplitude_m = 0.5\nperiod_s = 20.0",
        vehicle: str = "", params: str = "", duration_s: float = 150.0, extra: str = "") -> Trace:
    """The sea-trial mission (depth hold to the 3 m mean for 40 s, then cage tracking) on the given truth."""
    key = f'controller = "{controller}"\n' if controller is not None else ""
    path = tmp_path / f"at-sea-{controller}.toml"
    path.write_text(f"[scenario]\nduration_s = {duration_s}\n[vehicle]\ninitial_depth_m = 0.0\n{vehicle}\n"
                    f"[cage]\nmean_m = 3.0\n{cage}\n[control]\n{key}mode = \"mission\"\n"
                    f"[params]\nHANDOFF_S = 40.0\nMIS_DEPTH_M = 3.0\n{params}\n{extra}\n")
    return run_scenario(path)


def last(tr: Trace, window_s: float = 40.0) -> np.ndarray:
    """The true depth error over the last ``window_s`` of the run."""
    return np.asarray(tr.error_m[tr.t_s >= tr.t_s[-1] - window_s + 1e-9])


def test_buoyancy_bias_is_rejected_in_steady_state(tmp_path: Path) -> None:
    """A 24.5 N heavy vehicle (the sea trial's 0.25 m offset) tracks with a mean true error under 1 cm over the
    last 40 s on the product; the thesis's controller, same run, keeps its ~25 cm offset."""
    product = fly(tmp_path, "product", vehicle="heave_force_bias_N = 24.5")
    thesis = fly(tmp_path, "thesis", vehicle="heave_force_bias_N = 24.5")
    assert abs(last(product).mean()) < 0.01
    assert np.abs(last(product)).max() < 0.02
    assert last(thesis).mean() > 0.2


@pytest.mark.parametrize("force, moment", [(20.0, 0.0), (-30.0, 0.0), (0.0, 5.0)])
def test_depth_hold_has_no_offset_with_a_bias(tmp_path: Path, force: float, moment: float) -> None:
    """The product's depth hold (sliding mode on the estimates, the estimated bias's trim fed forward) holds a
    biased vehicle within 1 cm of its target over the last 40 s of 200 s, where the thesis's leaves an offset."""
    path = tmp_path / "hold.toml"
    path.write_text(f'[scenario]\nduration_s = 200\n[vehicle]\ninitial_depth_m = 3.0\nheave_force_bias_N = {force}\n'
                    f'pitch_moment_bias_Nm = {moment}\n[control]\nmode = "depth_hold"\n[params]\nHOLD_DEPTH_M = 3.0\n')
    tr = run_scenario(path)
    held = tr.depth_m[tr.t_s >= 160.0] - 3.0
    assert np.abs(held).max() < 0.01


def test_a_period_other_than_the_design_is_identified_and_tracked(tmp_path: Path) -> None:
    """A 26 s cage with the design at 20 s (CAGE_PERIOD_S): the product identifies it and tracks with zero
    steady-state error (|e| < 1 cm over the last 40 s); the thesis's controller keeps a persistent error."""
    kw = {"cage": "amplitude_m = 0.5\nperiod_s = 26.0", "params": "CAGE_PERIOD_S = 20.0", "duration_s": 200.0}
    product = fly(tmp_path, "product", **kw)
    thesis = fly(tmp_path, "thesis", **kw)
    assert np.abs(last(product)).max() < 0.01
    assert any(e.kind == "cage_id" and "26.0" in e.text for e in product.events)
    assert np.sqrt(np.mean(last(thesis) ** 2)) > 0.05


def test_a_redesign_in_flight_does_not_jump_the_planes(tmp_path: Path) -> None:
    """Each identification that redesigns the internal model changes the planes command at that step by less
    than 0.03 rad (the command's ordinary step-to-step change on this run is up to ~0.02 rad)."""
    tr = fly(tmp_path, "product", cage="amplitude_m = 0.5\nperiod_s = 26.0", params="CAGE_PERIOD_S = 20.0",
             duration_s=120.0)
    switches = [e.t_s for e in tr.events if e.kind == "cage_id" and "redesigned" in e.text]
    assert switches
    steps = np.abs(np.diff(tr.planes_rad))
    for t in switches:
        k = int(round(t / 0.125))
        if t > 40.0:  # tracking (before the handoff the law is not flying)
            assert steps[k - 1] < 0.03, (t, steps[k - 1])


def test_the_handoff_starts_from_the_cage_phase(tmp_path: Path) -> None:
    """After the 40 s handoff (cage at its mean, moving at its fastest) the product has |e| < 1 cm for good within
    10 s, the thesis's controller only after 25 s."""
    def settle(tr: Trace) -> float:
        bad = np.where((np.abs(tr.error_m) >= 0.01) & (tr.t_s >= 40.0))[0]
        return float(tr.t_s[bad[-1] + 1] - 40.0) if bad.size else 0.0

    assert settle(fly(tmp_path, "product")) < 10.0
    assert settle(fly(tmp_path, "thesis")) > 25.0


def test_product_is_the_default_controller(tmp_path: Path) -> None:
    """A scenario with no controller key flies the product law (its at-sea runtime built) and tracks the cage
    under 1 cm over the last 40 s."""
    tr = fly(tmp_path, None)
    core = core_for(tr.scenario)
    assert core.ctx.at_sea is not None and isinstance(core.ctx.at_sea.law, ProductController)
    assert np.abs(last(tr)).max() < 0.01


@pytest.mark.parametrize("name", ["sea-trial", "fig14", "fig16"])
def test_thesis_path_is_bit_identical_with_the_at_sea_runtime_built(name: str,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """With every at-sea switch off, building the at-sea runtime anyway changes no bit of a bundled thesis
    scenario's trace: the thesis's controller flies the thesis's arithmetic."""
    sc = load_scenario(name)
    plain = run_scenario(sc)
    monkeypatch.setattr(AtSea, "wanted", staticmethod(lambda params: True))
    built = StepRunner.for_scenario(sc).core.ctx.at_sea
    assert built is not None and built.law is None and built.vest is None
    forced = run_scenario(sc)
    for column in trace.TRACE_COLUMNS:
        a, b = np.asarray(getattr(plain, column)), np.asarray(getattr(forced, column))
        assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), column


def test_untrusted_sensors_leave_the_estimator_predicting(tmp_path: Path) -> None:
    """While the sensors are not trusted (NaN depth: the failsafe's blind ascent) the vehicle estimator only
    predicts: its state is exactly the model's prediction from the planes flown, no reading folded in."""
    runner = StepRunner(core_for(load_scenario(_write(tmp_path))))
    core = runner.core
    for k in range(80):
        t = k * 0.125
        runner.step(SensorSample(t, 3.0, 0.0, 0.0), CageSetpoint(3.0, 0.0, t))
    at_sea = core.ctx.at_sea
    assert at_sea is not None and at_sea.vest is not None
    shadow = copy.deepcopy(at_sea.vest)
    for k in range(80, 90):
        t = k * 0.125
        planes = core.ctx.last_planes_rad
        runner.step(Raw(t, math.nan, 0.0, 0.0, 0.0), CageSetpoint(3.0, 0.0, t))
        shadow.predict(planes)
        assert not core.ctx.sensors_trusted
        assert np.array_equal(at_sea.vest.x_hat, shadow.x_hat)


def test_setpoint_loss_is_bridged_by_the_cage_estimator(tmp_path: Path) -> None:
    """With LAT_COMP, once the relayed cage readings of a 0.5 m, 20 s cage stop, the cage target predicted by the
    cage estimator stays within 2 cm of the true cage for the next 10 s."""
    runner = StepRunner(core_for(load_scenario(_write(tmp_path))))

    def cage(t: float) -> float:
        return 3.0 + 0.5 * math.sin(2 * math.pi * t / 20.0)

    k = 0
    for k in range(8 * 90):
        t = k * 0.125
        runner.step(SensorSample(t, 3.0, 0.0, 0.0), CageSetpoint(cage(t), 0.0, t))
    target = runner.core.ctx.cage
    assert target.predictor is not None
    for j in range(1, 81):
        t = (k + j) * 0.125
        depth = target.depth_at(t)
        assert depth is not None and abs(depth - cage(t)) < 0.02, (t, depth, cage(t))


@dataclass(frozen=True)
class Raw:
    """A sensor step as it came (NaN allowed: the failsafes judge it)."""

    t_s: float
    depth_m: float
    pitch_rad: float
    pitch_rate_rad_s: float
    depth_rate_m_s: float


def _write(tmp_path: Path) -> Path:
    path = tmp_path / "product-hold.toml"
    path.write_text('[scenario]\nduration_s = 30.0\n[control]\nmode = "depth_hold"\n[params]\nHOLD_DEPTH_M = 3.0\n')
    return path


@dataclass(frozen=True)
class _TwoSineCage(CageMotion):
    """The thesis's sine (0.5 m, 20 s) plus a second one (0.25 m) at 1.3 times its frequency."""

    amplitude2_m: float = 0.25
    period2_s: float = 20.0 / 1.3

    def depth_m(self, t_s: float) -> float:
        return super().depth_m(t_s) + self.amplitude2_m * math.sin(2.0 * math.pi * t_s / self.period2_s)

    def rate_m_s(self, t_s: float) -> float:
        w = 2.0 * math.pi / self.period2_s
        return super().rate_m_s(t_s) + self.amplitude2_m * w * math.cos(w * t_s)


@pytest.mark.parametrize(("bank", "preview"), [(1, 0), (0, 0), (0, 1)])
def test_the_feedforward_bank_follows_a_two_sine_cage(bank: int, preview: int) -> None:
    """A cage of two sines (20 s and 1.3 times its frequency: irregular, one identified peak fits it badly): with
    the feedforward bank (FF_BANK, the preview off) the truth follows it within 1 mm over the last 40 s of 200 s, with
    the AR preview (PRV_ENABLE, the default) within 2 mm; the single-frequency Francis feedforward cannot (over 1 cm
    RMS)."""
    tr = run_scenario(Scenario(name="two-sine", path=None, duration_s=200.0, initial_depth_m=3.0,
                               cage=_TwoSineCage(),
                               params={"CAGE_PERIOD_S": 20.0, "FF_BANK": bank, "PRV_ENABLE": preview}))
    m = tr.t_s >= 160.0
    e = tr.depth_m[m] - tr.cage_m[m]
    if bank or preview:
        assert np.abs(e).max() < (0.001 if bank else 0.002)
    else:
        assert np.sqrt(np.mean(e**2)) > 0.01
