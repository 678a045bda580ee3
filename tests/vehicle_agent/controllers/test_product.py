"""The product's tracking law (vehicle_agent.controllers.product): its design against the plant's physics
(the sim bridge's truth plant), its closed loop's poles over the identification range, and its bumpless
frequency switch."""

from __future__ import annotations

import dataclasses
import math

import control as ct
import numpy as np
import pytest

from cagetrack.app.simulate import run_scenario
from cagetrack.cage import JonswapCage
from cagetrack.errors import DesignError
from cagetrack.scenario import Scenario, load_scenario
from cagetrack.vehicle import load_coefficients
from sim_bridge.plant import LinearPlant
from vehicle_agent.controllers.product import ProductController, ProductWeights, design_product
from vehicle_agent.estimators.cage import CageEstimator
from vehicle_agent.estimators.vehicle import VehicleEstimator

ARIES = load_coefficients("aries")
DT = 0.125
#: Periods sampled over the identification range (8 to 60 s).
PERIODS_S = tuple(float(p) for p in np.geomspace(8.0, 60.0, 9))


def period_sets(n: int) -> list[tuple[float, ...]]:
    """Sets of ``n`` distinct periods in 8..60 s, the first one sweeping the range."""
    ratios = (1.0, 1.6, 0.7)[:n]
    sets = []
    for T in PERIODS_S:
        ps = tuple(min(60.0, max(8.0, T * r)) for r in ratios)
        if len({round(p, 3) for p in ps}) == n:
            sets.append(ps)
    return sets


def closed_loop(design) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The plant and internal model under the law's feedback, in the error coordinates, shape (5+2K, 5+2K)."""
    d = design
    cz = np.array([0.0, 0.0, 0.0, 1.0])
    top = np.hstack([d.Ad - np.outer(d.Bd, d.Kx), -np.outer(d.Bd, d.Kxi)])
    bottom = np.hstack([np.outer(d.Bim, cz), d.Sim])
    return np.vstack([top, bottom])


@pytest.mark.parametrize("nfreq", [1, 2, 3])
def test_closed_loop_is_stable_at_every_period_of_the_identification_range(nfreq: int) -> None:
    """For CAGE_NFREQ 1..3 frequency sets over 8..60 s, every eigenvalue of plant + internal model under the
    law's feedback is inside the unit circle (and so is the vehicle estimator's error dynamics, below)."""
    for periods in period_sets(nfreq):
        d = design_product(ARIES, tuple(2 * math.pi / p for p in periods), DT)
        radius = np.abs(np.linalg.eigvals(closed_loop(d))).max()
        assert radius < 1.0, (periods, radius)
        # the internal model's own eigenvalues are the cage's (on the unit circle): the loop moved them all
        assert radius < 0.9995, (periods, radius)


def test_vehicle_estimator_error_dynamics_are_stable() -> None:
    """The vehicle estimator's steady error map (I - K H) A, fitted from its own responses to random readings,
    has every eigenvalue inside the unit circle (the separation principle: the loop on estimates is stable)."""
    est = VehicleEstimator(ARIES, DT, bias=True)
    est.reset(3.0, 0.0, 0.0)
    rng = np.random.default_rng(1)
    for _ in range(8000):  # the covariance freezes after about 430 s (3440 steps)
        est.predict(0.0)
        est.update(3.0 + 0.05 * rng.standard_normal(), 0.04 * rng.standard_normal(), 0.02 * rng.standard_normal())
        if est.steady:
            break
    assert est.steady
    xs, ys = [np.r_[est.x_hat, est.bias_hat]], []
    for _ in range(60):
        y = rng.standard_normal(3)
        est.predict(0.0)
        est.update(*y)
        ys.append(y)
        xs.append(np.r_[est.x_hat, est.bias_hat])
    X = np.array(xs)
    regressors = np.hstack([X[:-1], np.array(ys)])
    coef, *_ = np.linalg.lstsq(regressors, X[1:], rcond=None)
    F = coef[:6].T
    assert np.allclose(regressors @ coef, X[1:], atol=1e-9)  # the map is affine: the fit is exact
    assert np.abs(np.linalg.eigvals(F)).max() < 1.0


def test_feedforward_makes_the_truth_plant_follow_the_cage_exactly() -> None:
    """Started on the reference state Pi w and driven by Gamma w + Gamma_b b alone, the sim's plant (truth =
    design, with a 24.5 N heave bias) keeps its depth on the cage's (mean + two sinusoids) at every step."""
    omegas = (2 * math.pi / 20.0, 2 * math.pi / 13.0)
    d = design_product(ARIES, omegas, DT)
    bias = np.array([24.5, 0.0])
    plant = LinearPlant(ARIES, DT, 0.0, heave_force_bias_N=24.5)
    w = np.array([3.0, 0.3, 0.1, -0.05, 0.08])
    plant.x = d.Pi @ w + d.Pi_b @ bias
    worst = 0.0
    for _ in range(400):
        worst = max(worst, abs(plant.depth_m - float(d.Q @ w)))
        plant.step(float(d.Gamma @ w + d.Gamma_b @ bias))
        w = d.Sd @ w
    assert worst < 1e-9


def test_repeated_frequency_is_refused() -> None:
    """Two equal internal-model frequencies give no design: refused as a DesignError."""
    with pytest.raises(DesignError):
        design_product(ARIES, (0.3, 0.3), DT)


def test_frequency_switch_is_bumpless() -> None:
    """Switching the design from 20 s to 23 s (the cage estimator's bumpless map of the cage state) changes the
    planes command at that instant by less than 1e-9 rad: the internal model is re-initialised to take it up.
    The limit is 1 rad (wider than PLANES_LIM_RAD allows), so that the command, about 0.6 rad, is not saturated and
    must be kept exactly (a saturated one: the next test)."""
    d20 = design_product(ARIES, (2 * math.pi / 20.0,), DT)
    d23 = design_product(ARIES, (2 * math.pi / 23.0,), DT)
    law = ProductController(d20, 1.0)
    cage = CageEstimator((2 * math.pi / 20.0,), reading_sd_m=0.01)
    t = 0.0
    for k in range(400):  # a 0.3 m, 23 s cage read at 8 Hz
        t = k * DT
        cage.update(3.0 + 0.3 * math.sin(2 * math.pi * t / 23.0), t)
    x, b = np.array([0.05, 0.01, -0.02, 3.1]), np.array([5.0, 1.0])
    w_old = cage.state
    for _ in range(20):  # give the internal model a state of its own
        law.update(x, b, w_old)
    before = sum(law.command(x, b, law.governed(w_old, b)))
    cage.set_omegas((2 * math.pi / 23.0,))
    w_new = cage.state
    law.set_design(d23, x, b, w_old, w_new)
    after = sum(law.command(x, b, law.governed(w_new, b)))
    assert 0.01 < abs(before) < 1.0  # a command worth keeping, within the limit
    assert after == pytest.approx(before, abs=1e-9)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_switch_while_saturated_keeps_the_planes_at_the_limit_and_not_the_excess(sign: float) -> None:
    """Switching the design while the old law asks for several times the planes limit keeps the planes at that
    limit, and the internal model takes only what the new law needs to stay there (none when its feedforward and
    feedback are beyond it already), not the old law's excess: loaded with it, the free planes would hold the
    vehicle off the cage while it unwinds."""
    stiff = design_product(ARIES, (2 * math.pi / 26.8,), DT, ProductWeights(depth_m=0.005))
    soft = design_product(ARIES, (2 * math.pi / 24.5,), DT, ProductWeights(depth_m=0.02))
    law = ProductController(stiff, 0.4)
    w = np.array([4.0, 0.0, 0.0])
    b = np.zeros(2)
    x = np.array([-sign * 0.05, 0.0, sign * 0.1, 4.0])  # a heave and pitch the stiff law answers with several rad
    old = sum(law.command(x, b, law.governed(w, b)))
    assert sign * old > 3 * 0.4
    law.set_design(soft, x, b, w, w)
    uff, ufb, uim = law.command(x, b, law.governed(w, b))
    rest = uff + ufb
    assert float(np.clip(rest + uim, -0.4, 0.4)) == pytest.approx(sign * 0.4, abs=1e-9)
    assert abs(uim) <= max(0.0, 0.4 - sign * rest) + 1e-9


def test_the_governor_scales_an_unreachable_cage_in_phase() -> None:
    """A cage whose feedforward would need twice the planes limit is followed at the share that fits (the
    oscillation scaled, its mean kept), so the loop stays off the limits."""
    d = design_product(ARIES, (2 * math.pi / 12.0,), DT)
    law = ProductController(d, 0.4, ff_max=0.9)
    gain = float(np.hypot(d.Gamma[1], d.Gamma[2]))
    amp = 2 * 0.4 / gain
    w = np.array([3.0, amp, 0.0])
    governed = law.governed(w, np.zeros(2))
    assert governed[0] == 3.0
    assert float(np.hypot(governed[1], governed[2])) * gain == pytest.approx(0.9 * 0.4)


def test_weights_must_be_positive() -> None:
    """A zero LQR weight scale is refused."""
    with pytest.raises(ValueError):
        ProductWeights(depth_m=0.0)


@pytest.mark.parametrize("period_s", [8.0, 20.0, 60.0])
def test_preview_gains_are_the_augmented_dare_and_its_loop_is_stable(period_s: float) -> None:
    """The law's preview gains (closed form) are the gains one DARE gives on the plant and internal model stacked
    with a shift register of the cage's future increments, and that augmented closed loop has every eigenvalue
    inside the unit circle."""
    np_ = 40
    d = design_product(ARIES, (2 * math.pi / period_s,), DT, preview_steps=np_)
    w8 = ProductWeights()
    n, ni = 4, d.Sim.shape[0]
    cz = np.array([0.0, 0.0, 0.0, 1.0])
    m = n + ni + np_
    A = np.zeros((m, m))
    A[:n, :n] = d.Ad
    A[n:n + ni, :n] = np.outer(d.Bim, cz)
    A[n:n + ni, n:n + ni] = d.Sim
    A[3, n + ni] = -1.0  # z_{k+1} - r_{k+1} = (Ad x)_z - r_k - (r_{k+1} - r_k)
    A[n + ni:-1, n + ni + 1:] = np.eye(np_ - 1)  # the increments shift along; the last one is unknown (zero)
    B = np.zeros(m)
    B[:n] = d.Bd
    q = np.zeros(m)
    q[2], q[3] = 1.0 / w8.pitch_rad**2, 1.0 / w8.depth_m**2
    q[n:n + ni] = 1.0 / w8.oscillator_m_s**2
    q[n] = 1.0 / w8.integral_m_s**2
    K, _, _ = ct.dlqr(A, B.reshape(-1, 1), np.diag(q), np.array([[1.0 / w8.planes_rad**2]]))
    K = np.asarray(K).ravel()
    scale = np.max(np.abs(K[:n + ni]))
    assert np.max(np.abs(K[:n + ni] - np.r_[d.Kx, d.Kxi])) < 1e-6 * scale
    assert np.max(np.abs(K[n + ni:] - d.k_preview)) < 1e-6 * np.max(np.abs(d.k_preview))
    assert np.abs(np.linalg.eigvals(A - np.outer(B, K))).max() < 1.0


@pytest.mark.parametrize("tp_s", [15.0, 20.0])
def test_the_preview_brings_a_jonswap_cage_under_a_fifth_of_its_heave(tp_s: float) -> None:
    """On a JONSWAP cage (Hs 0.5 m, seed 1, the truth = the design, no noise) the truth's RMS error over the last
    60 s of 200 s is under 20 % of the cage's heave standard deviation with the product's defaults (the AR
    preview), and under half of what the same law makes with the preview off (the Francis feedforward)."""
    pct = {}
    for preview in (1, 0):
        tr = run_scenario(Scenario(name="jonswap", path=None, duration_s=200.0, initial_depth_m=3.0,
                                   cage=JonswapCage(3.0, 0.5, tp_s, seed=1),
                                   params={"CAGE_PERIOD_S": tp_s, "PRV_ENABLE": preview}))
        m = tr.t_s >= tr.t_s[-1] - 60.0 + 1e-9
        pct[preview] = 100 * np.sqrt(np.mean((tr.depth_m[m] - tr.cage_m[m]) ** 2)) / np.std(tr.cage_m[m])
    assert pct[1] < 20.0, pct
    assert pct[1] < 0.5 * pct[0], pct


def _default_weights(stiff: bool) -> ProductWeights:
    """The product's weights from its parameters' defaults (the stiff depth weight if ``stiff``)."""
    from vehicle_agent.params import PRODUCT_SPECS

    d = {s.name: float(s.default) for s in PRODUCT_SPECS}
    return ProductWeights(depth_m=d["PRD_STF_DEPTH_M" if stiff else "PRD_DEPTH_M"], pitch_rad=d["PRD_PITCH_RAD"],
                          planes_rad=d["PRD_PLANES_RAD"], integral_m_s=d["PRD_IM_M_S"],
                          oscillator_m_s=d["PRD_IM_M_S"])


@pytest.mark.parametrize("nfreq", [1, 2, 3])
def test_the_stiff_weight_loop_is_stable_at_every_period_of_the_identification_range(nfreq: int) -> None:
    """With the stiff depth weight (PRD_STF_DEPTH_M) and the preview, every eigenvalue of plant + internal model
    under the law's feedback is strictly inside the unit circle for frequency sets over 8..60 s."""
    for periods in period_sets(nfreq):
        d = design_product(ARIES, tuple(2 * math.pi / p for p in periods), DT, _default_weights(True),
                           preview_steps=40)
        radius = np.abs(np.linalg.eigvals(closed_loop(d))).max()
        assert radius < 0.9995, (periods, radius)


def _jonswap_rms_m(tp_s: float, hs_m: float, demand: float) -> tuple[float, bool]:
    """The truth's RMS error (m, sim trace: true depth minus cage) over the last 60 s of a 200 s JONSWAP mission
    flown by the product with PRD_STF_DEMAND ``demand``, and whether the stiff weight was switched in."""
    base = load_scenario("at-sea-noise")  # the sea-trial mission, noise-free (benchmarks/bench_at_sea.py's)
    sc = dataclasses.replace(base, noise={}, duration_s=200.0, cage=JonswapCage(3.0, hs_m, tp_s, seed=1),
                             params={**base.params, "CAGE_PERIOD_S": tp_s, "PRD_STF_DEMAND": demand})
    tr = run_scenario(sc)
    tail = tr.t_s >= tr.t_s[-1] - 60.0
    return float(np.sqrt(np.mean(tr.error_m[tail] ** 2))), any("stiff weight" in str(e) for e in tr.events)


def test_a_long_period_low_demand_sea_gets_the_stiff_weight_and_tracks_tighter() -> None:
    """On a JONSWAP Tp 25 s, Hs 0.5 m sea the scheduled stiff weight switches in and the true depth follows the cage
    to under 1 mm RMS, less than half the error of the same mission never stiff (PRD_STF_DEMAND 0)."""
    stiff_rms, switched = _jonswap_rms_m(25.0, 0.5, 0.35)
    soft_rms, never = _jonswap_rms_m(25.0, 0.5, 0.0)
    assert switched and not never
    assert stiff_rms < 0.001
    assert stiff_rms < 0.5 * soft_rms


def test_a_high_demand_sea_keeps_the_soft_weight() -> None:
    """A JONSWAP Tp 20 s, Hs 1 m sea (its significant amplitude over 0.4 of the planes' bound) never gets the stiff
    weight, and the true depth stays within 3 cm RMS of the cage."""
    rms, switched = _jonswap_rms_m(20.0, 1.0, 0.35)
    assert not switched
    assert rms < 0.03


def test_update_refuses_non_finite_estimates_and_takes_sequences():
    """A NaN or infinite estimate (plant, bias or cage state) is refused, and the law's state is kept; plain
    sequences are taken like arrays, giving the same command."""
    from cagetrack.errors import NonFiniteInputError

    d = design_product(ARIES, (2 * math.pi / 20.0,), DT)
    x, b, w = np.array([0.0, 0.0, 0.0, 3.2]), np.zeros(2), np.array([3.0, 0.5, 0.0])
    law = ProductController(d, 0.4)
    for bad in ("x", "b", "w"):
        for value in (math.nan, math.inf):
            args = {"x": x.copy(), "b": b.copy(), "w": w.copy()}
            args[bad][0] = value
            xi = law.xi.copy()
            with pytest.raises(NonFiniteInputError):
                law.update(args["x"], args["b"], args["w"])
            np.testing.assert_array_equal(law.xi, xi)
    as_lists = ProductController(d, 0.4)
    assert as_lists.update(list(x), list(b), list(w)).planes_rad == law.update(x, b, w).planes_rad
