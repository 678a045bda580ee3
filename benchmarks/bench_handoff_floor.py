"""The handoff's physical floor: how soon perfect knowledge can be within 1 cm of the cage after the handoff.

At the 40 s handoff of the sea trial the vehicle is at rest at 3 m (the depth hold) and the cage,
0.5 m at 20 s, passes its mean at its fastest (0.157 m/s). From that state the oracle
(:func:`cagetrack.oracle.fly_oracle`: perfect state and cage preview, the same 0.4 rad planes) and
the exact box-constrained receding-horizon QP (:func:`cagetrack.oracle.fly_constrained`) fly to the
cage; printed: the time from which |e| stays under 1 cm, the peak |e| and the share of saturated
steps, per weight and preview. Compare with the product's handoff settle time
(``benchmarks/bench_at_sea.py --cases handoff``). Asserts nothing. Run with::

    .venv/bin/python benchmarks/bench_handoff_floor.py
"""

from __future__ import annotations

import numpy as np

from cagetrack.cage import CageMotion
from cagetrack.modes import Mode
from cagetrack.oracle import OracleRun, fly_constrained, fly_oracle
from cagetrack.scenario import Scenario

BAND_M = 0.01


def settle_s(run: OracleRun) -> float:
    """The time from which |e| stays under 1 cm (inf if the last step is outside)."""
    bad = np.nonzero(np.abs(run.error_m) >= BAND_M)[0]
    if bad.size == 0:
        return 0.0
    if bad[-1] == run.error_m.size - 1:
        return float("inf")
    return float(run.t_s[bad[-1] + 1])


def main() -> None:
    sc = Scenario(name="handoff-floor", path=None, duration_s=60.0, initial_depth_m=3.0,
                  cage=CageMotion(3.0, 0.5, 20.0), mode=Mode.CAGE_TRACKING)
    print("law          r_planes  preview  settle<1cm  peak|e|  saturated")
    best = float("inf")
    for r in (1e-5, 1e-4, 1e-3, 1e-2):
        for preview in (0.0, 1.0, 3.0):
            run = fly_oracle(sc, preview, r_planes=r)
            s = settle_s(run)
            best = min(best, s)
            print(f"preview LQ   {r:8.0e}  {preview:5.1f} s  {s:8.2f} s  {np.max(np.abs(run.error_m)) * 100:5.1f} cm"
                  f"  {np.mean(run.saturated) * 100:5.1f} %")
    for r in (1e-4, 1e-3):
        run = fly_constrained(sc, 3.0, horizon_s=8.0, r_planes=r)
        s = settle_s(run)
        best = min(best, s)
        print(f"QP (8 s)     {r:8.0e}  {3.0:5.1f} s  {s:8.2f} s  {np.max(np.abs(run.error_m)) * 100:5.1f} cm"
              f"  {np.mean(run.saturated) * 100:5.1f} %")
    print(f"floor: |e| < 1 cm no sooner than {best:.2f} s after the handoff, with perfect knowledge")


if __name__ == "__main__":
    main()
