"""How well the identification does with Appendix A sensor noise, by run length.

Flies the bundled excitation run (``ident-excitation``, ``cagetrack/data/scenarios/``) for each length and
seed, identifies Zw, Zq, Mw, Mq from the sensor columns and prints each estimate's error
against the ARIES truth, the reported one-sigma standard error, and the z-score
(error / sigma). Also the literal thesis regression (eq 46/49) on the same data.

    .venv/bin/python benchmarks/ident_noise.py --minutes 30 360 --seeds 6 11 12
    .venv/bin/python benchmarks/ident_noise.py --open-loop ...   # noise added after the run

With several seeds it also prints, per run length, the RMS error over the seeds with the
RMS z-score in brackets, and the worst error.

``--open-loop`` flies the run without noise and adds the same noise to the log afterwards,
so the planes do not react to the noise (the closed-loop effect, see docs/ident.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

from cagetrack import ident
from cagetrack.app.simulate import run_scenario
from cagetrack.scenario import load_scenario
from cagetrack.vehicle import load_coefficients
from sim_bridge.sensors import APPENDIX_A_NOISE


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, nargs="+", default=[30.0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[6])
    ap.add_argument("--open-loop", action="store_true")
    args = ap.parse_args()
    aries = load_coefficients("aries")
    base = load_scenario("ident-excitation")
    print(f"{'min':>6} {'seed':>4} " + " ".join(f"{k + ' err % (z)':>18}" for k in ident.ESTIMATED)
          + f" {'thesis Zw/Zq/Mw/Mq err %':>28} {'s':>5}")
    for minutes in args.minutes:
        rel_err: dict[str, list[float]] = {k: [] for k in ident.ESTIMATED}
        z: dict[str, list[float]] = {k: [] for k in ident.ESTIMATED}
        for seed in args.seeds:
            t0 = time.perf_counter()
            sc = dataclasses.replace(base, duration_s=60.0 * minutes, seed=seed,
                                     noise={} if args.open_loop else base.noise)
            tr = run_scenario(sc)
            if args.open_loop:
                rng = np.random.default_rng(seed)
                n = tr.t_s.size
                noisy = {k: getattr(tr, k) + rng.normal(0.0, APPENDIX_A_NOISE[k], n)
                         for k in ("depth_m", "pitch_rad", "pitch_rate_rad_s", "depth_rate_m_s")}
            else:
                noisy = {k: getattr(tr, f"meas_{k}")
                         for k in ("depth_m", "pitch_rad", "pitch_rate_rad_s", "depth_rate_m_s")}
            log = ident.RunLog(t_s=tr.t_s, planes_rad=tr.planes_rad, **noisy)
            res = ident.identify(log, aries, window_s=(10.0, None), max_rel_std_error=math.inf)  # measure
            oe = res.output_error
            assert oe is not None
            cells = []
            for k in ident.ESTIMATED:
                err = getattr(oe, k) - getattr(aries, k)
                rel_err[k].append(100 * err / abs(getattr(aries, k)))
                z[k].append(err / oe.std_error[k])
                cells.append(f"{100 * err / abs(getattr(aries, k)):+8.1f} ({err / oe.std_error[k]:+5.1f})   ")
            th = " / ".join(f"{100 * (getattr(res.thesis, k) / getattr(aries, k) - 1):+.0f}"
                            for k in ident.ESTIMATED)
            print(f"{minutes:6.0f} {seed:4d} " + " ".join(f"{c:>18}" for c in cells)
                  + f" {th:>28} {time.perf_counter() - t0:5.1f}", flush=True)
        if len(args.seeds) > 1:  # over the seeds: RMS error (%), worst |error| (%), RMS z-score
            def rms(v: list[float]) -> float:
                return float(np.sqrt(np.mean(np.square(v))))
            print(f"{minutes:6.0f}  RMS " + " ".join(f"{rms(rel_err[k]):8.2f} ({rms(z[k]):5.2f})   "
                                                      for k in ident.ESTIMATED))
            print(f"{minutes:6.0f} worst " + " ".join(f"{max(rel_err[k], key=abs):+8.1f}           "
                                                       for k in ident.ESTIMATED), flush=True)


if __name__ == "__main__":
    main()
