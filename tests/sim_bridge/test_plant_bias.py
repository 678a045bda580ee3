"""A buoyancy (heave force) or trim (pitch moment) bias on the truth plant: the steady state physics predicts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cagetrack.app.simulate import run_scenario
from cagetrack.scenario import load_scenario
from cagetrack.vehicle import load_coefficients
from sim_bridge.plant import LinearPlant
from vehicle_agent.controllers.sliding_mode import FT_PER_M
from vehicle_agent.step import StepRunner


def trim(force_n: float, moment_nm: float) -> tuple[float, float]:
    """(theta, planes) that hold depth against the biases: eq 36 at rest in depth, q = 0 and zdot = w - U theta = 0.

    Heave row: Zw U theta + Zdpl delta + F = 0; pitch row: (Mw U + Mtheta) theta + Mdpl delta + Mb = 0.
    """
    c = load_coefficients("aries")
    rows = np.array([[c.Zw * c.U, c.Zdpl], [c.Mw * c.U + c.Mtheta, c.Mdpl]])
    theta, delta = np.linalg.solve(rows, [-force_n, -moment_nm])
    return float(theta), float(delta)


def test_unbiased_plant_is_unchanged():
    """Zero biases: the plant steps exactly as without the keys (the thesis's runs keep every bit)."""
    c = load_coefficients("aries")
    a, b = LinearPlant(c, 0.125, 3.0), LinearPlant(c, 0.125, 3.0, None, 0.0, 0.0)
    for k in range(200):
        a.step(0.1 * math.sin(k / 7))
        b.step(0.1 * math.sin(k / 7))
    np.testing.assert_array_equal(a.x, b.x)


def test_heavy_vehicle_with_planes_held_sinks_at_the_steady_rate_of_the_model():
    """A heavy vehicle, planes neutral: the heave and pitch settle where eq 36's first three rows balance F."""
    c = load_coefficients("aries")
    force = 50.0
    plant = LinearPlant(c, 0.125, 3.0, heave_force_bias_N=force)
    for _ in range(12000):  # 1500 s: 30 time constants of the slowest open-loop mode (-0.020 /s)
        plant.step(0.0)
    # rest in (w, q, theta): Zw w + (m U + Zq) q + F = 0, Mw w + Mq q + Mtheta theta = 0, q = 0
    w = -force / c.Zw
    theta = -c.Mw * w / c.Mtheta
    assert plant.x[0] == pytest.approx(w, rel=1e-6)
    assert plant.x[2] == pytest.approx(theta, rel=1e-6)
    assert plant.depth_rate_m_s == pytest.approx(w - c.U * theta, rel=1e-6)


@pytest.mark.parametrize("force, moment", [(20.0, 0.0), (-30.0, 0.0), (0.0, 5.0)])
def test_bias_under_depth_hold_leaves_the_offset_the_control_law_and_trim_predict(tmp_path: Path, force, moment):
    """Under the thesis's depth hold the vehicle settles at the trim (theta, planes) of the biased model and at the
    depth offset where the sliding-mode law gives that planes angle: deeper when heavy, shallower when light."""
    path = tmp_path / "bias.toml"
    path.write_text(f'[scenario]\nduration_s = 200\n[vehicle]\ninitial_depth_m = 3.0\nheave_force_bias_N = {force}\n'
                    f'pitch_moment_bias_Nm = {moment}\n[control]\ncontroller = "thesis"\nmode = "depth_hold"\n')
    sc = load_scenario(path)
    tr = run_scenario(sc)
    theta, delta = trim(force, moment)
    assert tr.pitch_rad[-1] == pytest.approx(theta, rel=1e-4, abs=1e-9)
    assert tr.planes_rad[-1] == pytest.approx(delta, rel=1e-4, abs=1e-9)
    # delta = G (k2 theta + eta tanh(sigma / phi)), sigma = -s2 theta + s3 FT (target - z), target the cage mean
    g = StepRunner.for_scenario(sc).core.ctx.smc.gains
    sigma = g.phi * math.atanh((delta / g.gain - g.k[1] * theta) / g.eta)
    offset = -(sigma + g.s[1] * theta) / (g.s[2] * FT_PER_M)
    measured = tr.depth_m[-1] - sc.cage.mean_m
    assert measured == pytest.approx(offset, rel=1e-3)
    if moment == 0.0:
        assert np.sign(measured) == np.sign(force)
