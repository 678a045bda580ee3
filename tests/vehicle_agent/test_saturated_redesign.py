"""A redesign while the planes are saturated (vehicle_agent.controllers.product.ProductController.set_design), flown
on the Monte Carlo mission that found it: run 42 of ``cagetrack montecarlo cagetrack/data/sea-states-full.toml``
(seed 0), a JONSWAP Hs 0.97 m, Tp 20.2 s sea beyond the planes' authority in its wave groups.

At 127 s the law left the stiff weight while asking for 8 rad; the bumpless switch matched that unsaturated
command, so the internal model took 3.8 rad of it and, with the planes free again, held the vehicle up to 2.17 m off
the cage (RMS 0.94 m over the last 60 s, the thesis's controller 0.39 m). The mission is written out here (the draws
of that run), so that it stays this mission whatever the table's future draws; it is judged on the truth's error.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from cagetrack.app.montecarlo import load_table, write_mission
from cagetrack.app.simulate import run_scenario
from cagetrack.scenario import load_scenario

#: Run 42's draws (``missions[42].draws`` of the Monte Carlo's JSON).
RUN_42 = {
    "cage.model": "jonswap", "cage.mean_m": 4.248812770088574, "cage.tp_s": 20.21858137461632,
    "cage.hs_m": 0.9690296039597317, "cage.gamma": 3.3, "cage.harmonics": 200, "cage.seed": 666159813,
    "vehicle.heave_force_bias_N": 12.80395418658187, "vehicle.pitch_moment_bias_Nm": 0.0,
    "sensors.noise_scale": 0.9858915805136139, "sensors.seed": 1288832072,
    "link.setpoint_latency_s": 0.9440475675019647, "link.setpoint_loss": 0.29629366364737036,
    "link.seed": 1225077129,
    "truth.Zw_dot": 1.0472516445733788, "truth.Zq_dot": 0.9646857990440924, "truth.Mw_dot": 0.8648847141856242,
    "truth.Mq_dot": 0.9373218820728783, "truth.Zw": 0.8383591074348985, "truth.Zq": 1.1315689767345214,
    "truth.Mw": 1.1292882677083251, "truth.Mq": 1.0699867796967268, "truth.Mtheta": 0.9450628690173352,
    "truth.Zdpl": 1.011275153702416, "truth.Mdpl": 1.0538926893367786,
}
ROOT = Path(__file__).resolve().parents[2]


def test_a_saturated_redesign_on_a_large_sea_does_not_hold_the_vehicle_off_the_cage(tmp_path: Path) -> None:
    """On run 42 the product's true depth error over the last 60 s has a smaller RMS than the thesis's controller's
    on the same mission (noise, losses, truth) and stays within 0.5 m (it reached 2.17 m)."""
    table = load_table(ROOT / "cagetrack" / "data" / "sea-states-full.toml")
    sc = load_scenario(write_mission(tmp_path, table, RUN_42, "montecarlo-0-42"))
    rms, worst = {}, {}
    for who in ("product", "thesis"):
        tr = run_scenario(dataclasses.replace(sc, controller=who))
        last = tr.t_s > tr.t_s[-1] - table.window_s
        err = tr.depth_m[last] - tr.cage_m[last]  # the truth's depth and cage, not the vehicle's estimates
        rms[who], worst[who] = float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err)))
    assert rms["thesis"] > 0.2  # the sea is a hard one: the thesis's controller is far off it
    assert rms["product"] < rms["thesis"]
    assert worst["product"] < 0.5
