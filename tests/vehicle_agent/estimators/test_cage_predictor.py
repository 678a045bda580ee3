"""The cage's AR predictor (vehicle_agent.estimators.cage_predictor): its h-second-ahead error on seeded JONSWAP
and sine cages against the true cage, against the predictors it replaces, through a slow lossy link."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cagetrack.cage import CageMotion, JonswapCage
from cagetrack.errors import NonFiniteInputError, OutOfRangeError
from vehicle_agent.estimators.cage import CageEstimator
from vehicle_agent.estimators.cage_predictor import CagePredictor

DT = 0.125


def fly_predictor(cage: CageMotion | JonswapCage, period_s: float, latency_s: float = 0.0, loss: float = 0.0,
                  horizons_s: tuple[float, ...] = (1.0, 2.0), seed: int = 1, steps: int = 1600
                  ) -> dict[str, dict[float, float]]:
    """Feed ``cage``'s readings (8 Hz, ``latency_s`` late, a share ``loss`` lost) to a cage estimator at the true
    peak period and the AR predictor as the agent does; over the second half, the RMS error (as % of the
    cage's heave sd there) of the cage ``h`` s past now predicted by the AR, by the estimator's oscillator
    carried forward, and by persistence (the newest reading held)."""
    rng = np.random.default_rng(seed)
    est = CageEstimator((2 * math.pi / period_s,), reading_sd_m=0.005)
    pred = CagePredictor()
    lag = int(round(latency_s / DT))
    errors: dict[str, dict[float, list[float]]] = {k: {h: [] for h in horizons_s} for k in ("ar", "osc", "hold")}
    newest = None
    for k in range(steps):
        t = k * DT
        est.predict_to(t)
        if k >= lag and rng.random() >= loss:
            stamp = (k - lag) * DT
            newest = cage.depth_m(stamp)
            est.update(newest, stamp)
            pred.record(est.depth_at(stamp), stamp)
        pred.poll(t)
        if k < steps // 2 or newest is None:
            continue
        ahead = pred.predict(np.array([t + h for h in horizons_s]))
        assert ahead is not None
        for h, a in zip(horizons_s, ahead, strict=True):
            truth = cage.depth_m(t + h)
            errors["ar"][h].append(a - truth)
            errors["osc"][h].append(est.depth_at(t + h) - truth)
            errors["hold"][h].append(newest - truth)
    sd = float(np.std([cage.depth_m(k * DT) for k in range(steps // 2, steps)]))
    return {k: {h: 100 * float(np.sqrt(np.mean(np.square(v)))) / sd for h, v in e.items()} for k, e in errors.items()}


@pytest.mark.parametrize(("tp_s", "bound_1s", "bound_2s"), [(15.0, 3.0, 10.0), (20.0, 2.0, 6.0)])
def test_ar_predicts_a_jonswap_cage_seconds_ahead(tp_s: float, bound_1s: float, bound_2s: float) -> None:
    """On a seeded JONSWAP cage (Hs 0.5 m), the AR's cage 1 s and 2 s ahead is within a few per cent of the heave
    sd (the bounds stated here), and many times better than the oscillator at the true peak carried forward and
    than persistence."""
    got = fly_predictor(JonswapCage(3.0, 0.5, tp_s, seed=1), tp_s)
    assert got["ar"][1.0] < bound_1s, got
    assert got["ar"][2.0] < bound_2s, got
    for h in (1.0, 2.0):
        assert got["ar"][h] < 0.25 * got["osc"][h], got
        assert got["ar"][h] < 0.25 * got["hold"][h], got


def test_ar_predicts_through_a_slow_lossy_link() -> None:
    """With the readings 0.7 s late and 30 % of them lost, the AR's cage 1 s past now (1.7 s past the newest
    reading) on a JONSWAP cage (Tp 20 s, Hs 0.5 m) stays under 8 % of the heave sd, below half the oscillator's."""
    got = fly_predictor(JonswapCage(3.0, 0.5, 20.0, seed=2), 20.0, latency_s=0.7, loss=0.3, horizons_s=(1.0,))
    assert got["ar"][1.0] < 8.0, got
    assert got["ar"][1.0] < 0.5 * got["osc"][1.0], got


def test_ar_predicts_a_sine_exactly() -> None:
    """A 0.5 m, 20 s sine is predicted 3 s ahead within 1 mm RMS (a sinusoid is an AR(2) process)."""
    cage = CageMotion(3.0, 0.5, 20.0)
    got = fly_predictor(cage, 20.0, horizons_s=(3.0,))
    assert got["ar"][3.0] * 0.5 / math.sqrt(2) / 100 < 0.001, got


def test_same_readings_same_prediction() -> None:
    """Two predictors fed the same readings predict the same cage to the last bit (the lockstep runs rely on it)."""
    cage = JonswapCage(3.0, 0.5, 15.0, seed=3)
    preds = []
    for _ in range(2):
        est = CageEstimator((2 * math.pi / 15.0,), reading_sd_m=0.005)
        p = CagePredictor(order=20, window_s=60.0)
        for k in range(800):
            est.predict_to(k * DT)
            est.update(cage.depth_m(k * DT), k * DT)
            p.record(est.depth_at(k * DT), k * DT)
            p.poll(k * DT)
        out = p.predict(100.0 + DT * np.arange(41))
        assert out is not None
        preds.append(out)
    assert np.array_equal(preds[0], preds[1])


def test_running_normal_equations_are_the_least_squares_of_the_window() -> None:
    """After the record has wrapped its window several times, the normal equations kept sample by sample are those
    of the samples held (each regressed on the p before it and a constant), and the fit predicts the next sample
    as a batch least squares does."""
    p = CagePredictor(order=8, window_s=60.0, min_record_s=30.0)
    cage = JonswapCage(3.0, 0.5, 12.0, seed=4)
    for k in range(2000):
        p.record(cage.depth_m(k * 0.25), k * 0.25)
    assert p.fit()
    y = p.history()
    rows = np.column_stack([np.ones(y.size - 8)] + [y[8 - j - 1:y.size - j - 1] for j in range(8)])
    gram = rows.T @ rows
    assert np.max(np.abs(p._gram - gram)) < 1e-9 * np.max(np.abs(gram))
    assert np.max(np.abs(p._rhs - rows.T @ y[8:])) < 1e-9 * np.max(np.abs(gram))
    coef, *_ = np.linalg.lstsq(rows, y[8:], rcond=None)
    nxt = cage.depth_m(2000 * 0.25)
    batch = p.offset_m + coef[0] + coef[1:] @ y[::-1][:8]
    ours = p.predict(np.array([2000 * 0.25]))
    assert ours is not None
    assert abs(float(ours[0]) - batch) < 1e-3
    assert abs(float(ours[0]) - nxt) < 0.01


def test_not_ready_before_its_record_and_none_too_far_ahead() -> None:
    """No prediction before the first fit's record; None past the recursion's reach; a gap longer than the window
    starts afresh."""
    p = CagePredictor(order=10, window_s=60.0, min_record_s=30.0, max_ahead_s=4.0)
    assert p.predict(np.array([0.0])) is None
    for k in range(100):
        p.record(3.0 + 0.3 * math.sin(0.1 * k), k * 0.25)
        p.poll(k * 0.25)
    assert not p.ready
    for k in range(100, 200):
        p.record(3.0 + 0.3 * math.sin(0.1 * k), k * 0.25)
        p.poll(k * 0.25)
    assert p.ready
    assert p.predict(np.array([49.75 + 3.9])) is not None
    assert p.predict(np.array([49.75 + 4.5])) is None
    p.record(3.0, 49.75 + 61.0)
    assert not p.ready and p.history().size == 1


@pytest.mark.parametrize("kwargs", [{"order": 1}, {"order": 2.5}, {"window_s": -1.0}, {"every_s": 0.0},
                                    {"order": 60, "window_s": 30.0}])
def test_bad_settings_are_refused(kwargs: dict[str, float]) -> None:
    """An order under 2 or not whole, a non-positive time, a window too short for the first fit: refused."""
    with pytest.raises(OutOfRangeError):
        CagePredictor(**kwargs)  # type: ignore[arg-type]


def test_non_finite_stamp_is_refused() -> None:
    """A NaN stamp is refused, not recorded."""
    p = CagePredictor()
    with pytest.raises(NonFiniteInputError):
        p.record(3.0, float("nan"))
