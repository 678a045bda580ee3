"""Issue 13's Targets table, measured: each case flown by the thesis's controller and the product's, side by side.

Every row comes from one run per controller of the same scenario (the same draw, the same noise seeds), judged
from the truth (``error_m = depth_m - cage_m`` of the in-process trace), beside the issue's target. It measures
whatever ``controller = "product"`` is in the tree it runs in; asserts nothing. Run with::

    .venv/bin/python benchmarks/bench_at_sea.py [--quick] [--cases noise,bias,...] [--runs N] [--jobs J]

Cases (``--cases``, comma separated; all by default):

* ``period``: 0.5 m sine at 12, 15, 26 and 30 s, the design at 20 s, noise-free: time after the handoff until
  |e| stays under 1 cm, in cage periods (target <= 3);
* ``noise``: ``at-sea-noise`` (Appendix A noise, 20 s cage): RMS over the last 40 s (target <= 2 cm);
* ``bias``: ``at-sea-bias`` (24.5 N heavy): offset, the mean error over the last 40 s (target <= 1 cm);
* ``link``: ``at-sea-link`` (noise, 0.7 s latency, 30 % loss): RMS over the last 40 s (target <= 2 cm);
* ``jonswap``: JONSWAP Tp 15 and 20 s x Hs 0.3 and 0.5 m, designed at Tp: RMS over the last 60 s of 200 s as a
  share of the cage's heave standard deviation there, the worst of the grid (target <= 20 %);
* ``budget``: the JONSWAP error split, Tp 15 and 20 s, Hs 0.5 m: the cage predictor's error 1, 2 and 3 s ahead on
  the mission's readings, the product without its preview (PRV_ENABLE 0), the oracle with a perfect 5 s preview;
* ``oracle``: JONSWAP Tp 10, 15, 20, 25 s x Hs 0.5, 1.0 m: RMS over the oracle's (``cagetrack.oracle``, 3 s
  of perfect preview; its RMS floored at 1 mm in the ratio), one row per point (target <= 1.5);
* ``handoff``: the sea-trial mission, noise-free: time after the 40 s handoff until |e| stays under 1 cm
  (target <= 5 s);
* ``envelope``: the zero-error tracking envelope (``cagetrack.app.envelope``, designed at each T, from rest on
  the mean) as a share of the authority bound, the lowest over T = 12..60 s (target >= 95 % at every T);
* ``speed``: CPU time of one ``at-sea-link`` mission in process, the product with and without its preview;
* ``montecarlo``: ``cagetrack montecarlo`` over the bundled ``sea-states.toml`` (the operating limit) and
  ``sea-states-full.toml`` (every sea): share of missions within 10 cm for the whole last 60 s (target >= 99 %).
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from cagetrack.app import montecarlo as mc
from cagetrack.app.envelope import authority_bound_m, max_tracked_amplitude_m
from cagetrack.app.simulate import Trace, run_scenario
from cagetrack.cage import CageMotion, JonswapCage
from cagetrack.oracle import fly_oracle
from cagetrack.scenario import Scenario, load_scenario

WHO = ("thesis", "product")
ENVELOPE_PERIODS_S = (12.0, 14.0, 16.0, 18.0, 20.0, 22.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 60.0)


@dataclass(frozen=True)
class Row:
    """One printed row: a case, its figure per controller (text), the target, and whether the product meets it."""

    case: str
    figure: str
    thesis: str
    product: str
    target: str
    met: bool | None  # None: not measurable here (e.g. no oracle)


def fly_both(sc: Scenario) -> dict[str, Trace]:
    """The scenario flown by the thesis's controller and the product's (its [params] on top of either)."""
    return {who: run_scenario(dataclasses.replace(sc, controller=who)) for who in WHO}


def last(tr: Trace, window_s: float) -> np.ndarray:
    """The mask of the final ``window_s``."""
    mask: np.ndarray = tr.t_s >= tr.t_s[-1] - window_s + 1e-9
    return mask


def rms_last(tr: Trace, window_s: float) -> float:
    return float(np.sqrt(np.mean(tr.error_m[last(tr, window_s)] ** 2)))


def settle_after_handoff_s(tr: Trace, band_m: float = 0.01) -> float | None:
    handoff = tr.handoff_s
    return None if handoff is None else mc.settle_after_s(tr.t_s, tr.error_m, handoff, band_m)


def cm(v: float) -> str:
    return f"{100 * v:.2f} cm"


def mission_base() -> Scenario:
    """The sea-trial mission (0.5 m, 20 s cage at 3 m, 40 s handoff), noise-free, with the product's defaults."""
    return dataclasses.replace(load_scenario("at-sea-noise"), noise={}, name="sea-trial-mission")


# --- the cases ----------------------------------------------------------------------------------------------


def case_period(quick: bool) -> list[Row]:
    rows = []
    for period in ((12.0, 30.0) if quick else (12.0, 15.0, 26.0, 30.0)):
        sc = dataclasses.replace(mission_base(), cage=CageMotion(3.0, 0.5, period), duration_s=40.0 + 10 * period,
                                 params={**mission_base().params, "CAGE_PERIOD_S": 20.0})
        trs = fly_both(sc)

        def periods(who: str, trs: dict[str, Trace] = trs, period: float = period) -> str:
            s = settle_after_handoff_s(trs[who])
            return "never (persistent error)" if s is None else f"{s / period:.2f} periods ({s:.1f} s)"
        s_product = settle_after_handoff_s(trs["product"])
        bound = authority_bound_m(period)
        note = f"; 0.5 m > the authority bound {bound:.2f} m: no controller can" if bound < 0.5 else ""
        rows.append(Row(f"0.5 m sine at {period:g} s, design 20 s, noise-free",
                        f"|e| < 1 cm after handoff (of {10 * period:g} s flown){note}", periods("thesis"),
                        periods("product"), "<= 3 periods", s_product is not None and s_product <= 3 * period))
    return rows


def _scenario_case(name: str, label: str, figure: str, measure: Callable[[Trace], float], target_m: float
                   ) -> list[Row]:
    trs = fly_both(load_scenario(name))
    v = {who: measure(trs[who]) for who in WHO}
    return [Row(label, figure, cm(v["thesis"]), cm(v["product"]), f"<= {cm(target_m)}",
                bool(abs(v["product"]) <= target_m))]


def case_noise(quick: bool) -> list[Row]:
    return _scenario_case("at-sea-noise", "Appendix A noise, 20 s cage (at-sea-noise)", "RMS, last 40 s",
                          lambda tr: rms_last(tr, 40.0), 0.02)


def case_bias(quick: bool) -> list[Row]:
    return _scenario_case("at-sea-bias", "24.5 N heavy (at-sea-bias)", "offset: mean error, last 40 s",
                          lambda tr: float(np.mean(tr.error_m[last(tr, 40.0)])), 0.01)


def case_link(quick: bool) -> list[Row]:
    return _scenario_case("at-sea-link", "noise + 0.7 s latency + 30 % loss (at-sea-link)", "RMS, last 40 s",
                          lambda tr: rms_last(tr, 40.0), 0.02)


def jonswap_scenario(tp_s: float, hs_m: float, seed: int = 1) -> Scenario:
    """The mission against a JONSWAP cage, 200 s, designed at Tp."""
    base = mission_base()
    return dataclasses.replace(base, name=f"jonswap-Tp{tp_s:g}-Hs{hs_m:g}", duration_s=200.0,
                               cage=JonswapCage(3.0, hs_m, tp_s, seed=seed),
                               params={**base.params, "CAGE_PERIOD_S": tp_s})


def pct_heave(tr: Trace, window_s: float = 60.0) -> float:
    f = mc.mission_figures(tr.t_s, tr.error_m, tr.cage_m, 40.0, window_s)
    return f.rms_pct_heave_std


def case_jonswap(quick: bool) -> list[Row]:
    grid = [(15.0, 0.5)] if quick else [(tp, hs) for tp in (15.0, 20.0) for hs in (0.3, 0.5)]
    got: dict[str, list[float]] = {who: [] for who in WHO}
    for tp, hs in grid:
        trs = fly_both(jonswap_scenario(tp, hs))
        for who in WHO:
            got[who].append(pct_heave(trs[who]))

    def text(who: str) -> str:
        return f"{min(got[who]):.0f}..{max(got[who]):.0f} %"
    return [Row(f"JONSWAP Tp {'/'.join(f'{tp:g}' for tp in sorted({g[0] for g in grid}))} s, Hs "
                f"{'/'.join(f'{hs:g}' for hs in sorted({g[1] for g in grid}))} m, designed at Tp",
                "RMS / heave std, last 60 s (range over the grid)", text("thesis"), text("product"), "<= 20 %",
                max(got["product"]) <= 20.0)]


#: Below this the oracle's RMS is taken as this (1 mm) in the ratio: where the planes have the authority the oracle
#: tracks to a fraction of a millimetre, and a ratio to that says nothing about the controller.
ORACLE_FLOOR_M = 0.001


def case_oracle(quick: bool) -> list[Row]:
    grid = [(15.0, 0.5), (25.0, 1.0)] if quick else [(tp, hs) for tp in (10.0, 15.0, 20.0, 25.0) for hs in (0.5, 1.0)]
    rows = []
    for tp, hs in grid:
        sc = jonswap_scenario(tp, hs)
        trs = fly_both(sc)
        o = mc.fly(sc, mc.ORACLE, 60.0)
        judged = o.t_s >= o.t_s[-1] - 60.0 + 1e-9
        o_rms = float(np.sqrt(np.mean(o.error_m[judged] ** 2)))
        o_pct = 100 * o_rms / float(np.std(o.cage_m[judged]))
        ratio = {who: rms_last(trs[who], 60.0) / max(o_rms, ORACLE_FLOOR_M) for who in WHO}

        def text(who: str, ratio: dict[str, float] = ratio, trs: dict[str, Trace] = trs) -> str:
            return f"{ratio[who]:.2f}x ({cm(rms_last(trs[who], 60.0))})"
        rows.append(Row(f"JONSWAP Tp {tp:g} s, Hs {hs:g} m, designed at Tp",
                        f"RMS, last 60 s / the oracle's {cm(o_rms)} ({o_pct:.1f} % of heave std; floored at "
                        f"{cm(ORACLE_FLOOR_M)})", text("thesis"), text("product"), "<= 1.5x",
                        ratio["product"] <= 1.5))
    return rows


def case_handoff(quick: bool) -> list[Row]:
    trs = fly_both(mission_base())
    s = {who: settle_after_handoff_s(trs[who]) for who in WHO}

    def text(who: str) -> str:
        v = s[who]
        return "never" if v is None else f"{v:.2f} s"
    return [Row("handoff at 40 s (sea-trial mission, noise-free)", "|e| < 1 cm after the handoff", text("thesis"),
                text("product"), "<= 5 s", s["product"] is not None and s["product"] <= 5.0)]


def _envelope_point(who: str, period_s: float) -> tuple[str, float, float]:
    # each controller as a scenario names it: the thesis's preset, or the product's defaults
    tracked = max_tracked_amplitude_m(period_s, None, "zero", controller=who)
    return who, period_s, tracked / authority_bound_m(period_s)


def case_envelope(quick: bool, jobs: int) -> list[Row]:
    periods = (12.0, 30.0, 60.0) if quick else ENVELOPE_PERIODS_S
    work = [(who, T) for who in WHO for T in periods]
    with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn")) as pool:
        got = list(pool.map(_envelope_point, *zip(*work, strict=True)))
    ratio = {(who, T): r for who, T, r in got}

    def text(who: str) -> str:
        worst = min(periods, key=lambda T: ratio[(who, T)])
        each = ", ".join(f"{T:g}: {100 * ratio[(who, T)]:.0f}" for T in periods)
        return f"lowest {100 * ratio[(who, worst)]:.0f} % at {worst:g} s ({each})"
    return [Row(f"tracking envelope, T {periods[0]:g}..{periods[-1]:g} s", "zero-error amplitude / bound",
                text("thesis"), text("product"), ">= 95 % at every T",
                min(ratio[("product", T)] for T in periods) >= 0.95)]


#: The bundled tables the Monte Carlo case runs: the operating limit (the default) and every sea, beyond it too.
MC_TABLES = (("sea-states.toml", None), ("sea-states-full.toml", mc.DEFAULT_TABLE.with_name("sea-states-full.toml")))


def case_montecarlo(quick: bool, jobs: int, runs: int) -> list[Row]:
    rows = []
    for name, path in MC_TABLES:
        table = mc.load_table(path)
        results = mc.run_montecarlo(table, runs, seed=0, jobs=jobs)
        summary = mc.summarize(results, mc.CONTROLLERS)

        def text(who: str, summary: dict = summary) -> str:  # type: ignore[type-arg]
            s = summary[who]
            return (f"{100 * s['within_10cm_share']:.1f} % (RMS median {cm(s['rms_m']['median'])}, "
                    f"p95 {cm(s['rms_m']['p95'])})")
        oracle = f"; oracle {text(mc.ORACLE)}" if mc.ORACLE in summary else ""
        rows.append(Row(f"Monte Carlo, {runs} missions of {name} (seed 0)", f"within 10 cm for the last 60 s{oracle}",
                        text("thesis"), text("product"), ">= 99 %", summary["product"]["within_10cm_share"] >= 0.99))
    return rows


def predictor_error_pct(sc: Scenario, horizons_s: tuple[float, ...]) -> list[float]:
    """The product's cage predictor (its defaults) fed this mission's cage readings (8 Hz, clean, none lost) through
    a cage estimator at Tp: RMS error of the cage ``h`` s past the newest reading over the last 60 s of the
    mission, as % of the heave std there (what the law's preview is given, against the truth)."""
    import math

    from vehicle_agent.estimators.cage import CageEstimator
    from vehicle_agent.estimators.cage_predictor import CagePredictor

    dt = sc.dt_s
    tp = float(sc.params["CAGE_PERIOD_S"])
    est, pred = CageEstimator((2 * math.pi / tp,), reading_sd_m=0.005), CagePredictor(max_ahead_s=7.0)
    errors: list[list[float]] = [[] for _ in horizons_s]
    for k in range(sc.steps):
        t = k * dt
        y = sc.cage.depth_m(t)
        est.predict_to(t)
        est.update(y, t)
        pred.record(y, t)
        pred.poll(t)
        if t >= sc.duration_s - 60.0 and (ahead := pred.predict(np.array([t + h for h in horizons_s]))) is not None:
            for e, h, a in zip(errors, horizons_s, ahead, strict=True):
                e.append(float(a) - sc.cage.depth_m(t + h))
    sd = float(np.std([sc.cage.depth_m(k * dt) for k in range(sc.steps) if k * dt >= sc.duration_s - 60.0]))
    return [100 * float(np.sqrt(np.mean(np.square(e)))) / sd for e in errors]


def fly_with_perfect_prediction(sc: Scenario) -> Trace:
    """The product flown with its cage predictor replaced by the true cage (in process, for the budget only): what
    is left is the law's and the estimators' share; the rest of the product's error is prediction."""
    from vehicle_agent.estimators.cage_predictor import CagePredictor

    real = CagePredictor.predict

    def truth(self: CagePredictor, times_s: np.ndarray) -> np.ndarray | None:
        if real(self, times_s) is None:  # not fitted yet: as the product (its fallback) would be
            return None
        return np.array([sc.cage.depth_m(float(t)) for t in times_s])

    CagePredictor.predict = truth  # type: ignore[method-assign]
    try:
        return run_scenario(dataclasses.replace(sc, controller="product"))
    finally:
        CagePredictor.predict = real  # type: ignore[method-assign]


def case_budget(quick: bool) -> list[Row]:
    """The product's JONSWAP error split: what its predictor gets wrong 1 and 2 s ahead (the plant's lead), what the
    same law makes without the preview, and the oracle's floor with a perfect 5 s preview."""
    grid = [(15.0, 0.5)] if quick else [(15.0, 0.5), (20.0, 0.5)]
    rows = []
    for tp, hs in grid:
        sc = jonswap_scenario(tp, hs)
        product = pct_heave(run_scenario(dataclasses.replace(sc, controller="product")))
        no_preview = pct_heave(run_scenario(dataclasses.replace(sc, controller="product",
                                                                params={**sc.params, "PRV_ENABLE": 0})))
        perfect = pct_heave(fly_with_perfect_prediction(sc))
        p1, p2, p3 = predictor_error_pct(sc, (1.0, 2.0, 3.0))
        o = fly_oracle(sc, preview_s=5.0)
        judged = o.t_s >= o.t_s[-1] - 60.0 + 1e-9
        o_pct = 100 * float(np.sqrt(np.mean(o.error_m[judged] ** 2))) / float(np.std(o.cage_m[judged]))
        rows.append(Row(f"error budget, JONSWAP Tp {tp:g} s, Hs {hs:g} m",
                        f"product / its law given the true cage ahead (control) / without preview; its predictor's "
                        f"error 1 / 2 / 3 s ahead {p1:.1f} / {p2:.1f} / {p3:.1f} %; the oracle (perfect 5 s preview) "
                        f"{o_pct:.1f} %", "-",
                        f"{product:.1f} % / {perfect:.1f} % / {no_preview:.1f} % of heave std", "<= 20 %",
                        product <= 20.0))
    return rows


def case_speed(quick: bool) -> list[Row]:
    """CPU time of one in-process ``at-sea-link`` mission (150 s), median of 5, the product with and without its
    preview (PRV_ENABLE 0), measured in the same run."""
    import statistics

    sc = load_scenario("at-sea-link")
    got = {}
    for preview in (1, 0):
        times = []
        for _ in range(3 if quick else 5):
            t0 = time.process_time()
            run_scenario(dataclasses.replace(sc, params={**sc.params, "PRV_ENABLE": preview}))
            times.append(time.process_time() - t0)
        got[preview] = statistics.median(times)
    ratio = got[1] / got[0]
    return [Row("per-mission cost (at-sea-link, 150 s in process, CPU time)", "median; product / without preview",
                "-", f"{got[1]:.2f} s / {got[0]:.2f} s ({ratio:.2f}x)", "<= 2x without it", ratio <= 2.0)]


CASES = ("period", "noise", "bias", "link", "jonswap", "budget", "oracle", "handoff", "envelope", "montecarlo",
         "speed")


def tree_state() -> str:
    """The git commit the benchmark measures (with -dirty), or "unknown"."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], capture_output=True, text=True, timeout=10,
                             cwd=Path(__file__).resolve().parent, check=False)
        branch = subprocess.run(["git", "rev-parse", "--abbrev-ref", "HEAD"], capture_output=True, text=True,
                                timeout=10, cwd=Path(__file__).resolve().parent, check=False)
        return f"{branch.stdout.strip()} {out.stdout.strip()}".strip() or "unknown"
    except OSError:
        return "unknown"


def print_table(rows: Iterable[Row]) -> None:
    print("| case | figure | thesis controller | product | target | product meets it |")
    print("| --- | --- | --- | --- | --- | --- |")
    for r in rows:
        met = "-" if r.met is None else ("yes" if r.met else "no")
        cells = (r.case, r.figure, r.thesis, r.product, r.target, met)
        print("| " + " | ".join(c.replace("|", r"\|") for c in cells) + " |")


def main() -> None:
    """Print the measured Targets table (markdown)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller grids, fewer periods, 10 Monte Carlo missions")
    ap.add_argument("--cases", default=",".join(CASES), help=f"comma-separated subset of {', '.join(CASES)}")
    ap.add_argument("--runs", type=int, default=None, help="Monte Carlo missions (default 100, --quick 10)")
    ap.add_argument("--jobs", type=int, default=2, help="processes for the envelope and the Monte Carlo")
    a = ap.parse_args()
    cases = [c.strip() for c in a.cases.split(",") if c.strip()]
    unknown = [c for c in cases if c not in CASES]
    if unknown:
        ap.error(f"unknown case(s) {', '.join(unknown)}; known: {', '.join(CASES)}")
    runs = a.runs if a.runs is not None else (10 if a.quick else 100)
    if runs < 1 or a.jobs < 1:
        ap.error("--runs and --jobs must be at least 1")
    print(f"python {platform.python_version()} on {platform.machine()}, numpy {np.__version__}; tree {tree_state()}"
          f"{'; --quick' if a.quick else ''}")
    rows: list[Row] = []
    for case in cases:
        t0 = time.perf_counter()
        if case == "envelope":
            rows += case_envelope(a.quick, a.jobs)
        elif case == "montecarlo":
            rows += case_montecarlo(a.quick, a.jobs, runs)
        else:
            rows += globals()[f"case_{case}"](a.quick)
        print(f"  {case}: {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    print_table(rows)


if __name__ == "__main__":
    main()
