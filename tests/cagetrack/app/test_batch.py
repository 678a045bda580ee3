"""The batch path (cagetrack.app.batch) against the single mission flown through the agent core."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from cagetrack.app import montecarlo as mc
from cagetrack.app.batch import BatchRefused, check_draws, fly_batch

RUNS = 200


def _table(duration_s: float = 150.0, link: dict[str, mc.Dist] | None = None) -> mc.SeaStateTable:
    """The bundled table with 150 s missions and its own setpoint link (or ``link``'s distributions)."""
    t = mc.load_table()
    d = dict(t.dists)
    if link is not None:
        d["link"] = {**d["link"], **link}
    d["mission"] = {**d["mission"], "duration_s": mc.Dist("constant", (duration_s,))}
    return dataclasses.replace(t, dists=d)


PERFECT = {k: mc.Dist("constant", (0.0,)) for k in ("setpoint_latency_s", "setpoint_loss")}


def _assert_equal_to_one_by_one(table: mc.SeaStateTable, runs: int, tmp_path: Path) -> None:
    """``runs`` draws of ``table`` flown as arrays give the truth's depth of each flown alone through the agent
    core to 1e-9 m, and every mission tracked a moving cage (not resting at the surface)."""
    draws = [mc.draw_mission(table, 11, i) for i in range(runs)]
    assert {d["cage.model"] for d in draws} == {"sine", "jonswap"}
    assert any(d["sensors.noise_scale"] > 0.5 for d in draws)
    batch = fly_batch(table, draws)
    assert not batch.unflown
    for i in range(runs):
        _, sc = mc.mission_scenario(table, 11, i, tmp_path)
        one = mc.fly(sc, "thesis")
        np.testing.assert_array_equal(one.t_s, batch.t_s)
        np.testing.assert_allclose(batch.depth_m[i], one.depth_m, rtol=0, atol=1e-9)
        np.testing.assert_allclose(batch.cage_m[i], one.cage_m, rtol=0, atol=1e-9)
    assert np.all(np.ptp(batch.depth_m[:, -480:], axis=1) > 0.05)


def test_batch_equals_the_one_by_one_runs_to_a_nanometre(tmp_path: Path) -> None:
    """200 drawn missions of the bundled table (sine and JONSWAP cages, noise, biases, coefficient errors, the
    setpoint link's latency of up to 1 s and loss of up to 30 %: extrapolated and stale-predicted targets) flown
    as arrays give the truth's depth of each mission flown alone through the agent core to 1e-9 m."""
    table = _table()
    draws = [mc.draw_mission(table, 11, i) for i in range(RUNS)]
    # the link's whole range is drawn: readings late by up to 8 steps and runs of losses that go stale
    assert max(d["link.setpoint_latency_s"] for d in draws) > 0.875
    assert max(d["link.setpoint_loss"] for d in draws) > 0.25
    _assert_equal_to_one_by_one(table, RUNS, tmp_path)


def test_batch_with_a_perfect_link_equals_the_one_by_one_runs(tmp_path: Path) -> None:
    """With a perfect setpoint link (every reading at once: the target is the cage itself) 60 missions flown as
    arrays equal the one-by-one runs to 1e-9 m."""
    _assert_equal_to_one_by_one(_table(link=PERFECT), 60, tmp_path)


def test_missions_the_arrays_cannot_fly_are_named_and_flown_one_by_one(tmp_path: Path) -> None:
    """A link that loses every reading (no setpoint by the hand-off: the vehicle holds depth) and one losing
    most (gaps reaching the setpoint-loss failsafe) are named unflown, with why, their rows NaN; the Monte
    Carlo batch flies them one by one and scores every run as the one-by-one runs do."""
    dead = _table(link={"setpoint_loss": mc.Dist("constant", (1.0,))})
    b = fly_batch(dead, [mc.draw_mission(dead, 3, i) for i in range(4)])
    assert sorted(b.unflown) == [0, 1, 2, 3]
    assert all("FS_SP_PREDICT_S" in why for why in b.unflown.values())
    assert np.all(np.isnan(b.depth_m))
    lossy = _table(link={"setpoint_loss": mc.Dist("constant", (0.97,))})
    draws = [mc.draw_mission(lossy, 3, i) for i in range(6)]
    b = fly_batch(lossy, draws)
    assert 0 < len(b.unflown) < 6  # some gaps reach 20 s, some do not
    for i in range(6):
        assert np.all(np.isnan(b.depth_m[i])) == (i in b.unflown)
    one = mc.run_montecarlo(lossy, 6, 3, controllers=["thesis"])
    many = mc.run_montecarlo(lossy, 6, 3, controllers=["thesis"], batch=True)
    _assert_same_figures(one, many, 1e-9)


def test_a_cage_outside_the_depth_limits_is_left_to_the_one_by_one_run(tmp_path: Path) -> None:
    """A cage reading above the surface (the vehicle refuses that setpoint, and the single run fails with its
    error) is not flown as arrays: the mission is named unflown, saying why; the others fly."""
    table = _table()
    draws = [mc.draw_mission(table, 5, i) for i in range(3)]
    draws[1] = {**draws[1], "cage.model": "sine", "cage.mean_m": 0.2, "cage.amplitude_m": 0.5}
    b = fly_batch(table, draws)
    assert list(b.unflown) == [1] and "depth limits" in b.unflown[1]
    assert np.all(np.isfinite(b.depth_m[[0, 2]]))


def test_batch_refuses_a_key_it_does_not_know() -> None:
    """A draw key outside what the batch flies is refused by name, not ignored."""
    draws = mc.draw_mission(_table(), 1, 0)
    with pytest.raises(BatchRefused, match="cage.wobble"):
        check_draws({**draws, "cage.wobble": 1.0})


def _perfect_link_table(tmp_path: Path) -> Path:
    """The bundled table's text with a perfect setpoint link and 120 s missions, as a file."""
    text = mc.DEFAULT_TABLE.read_text(encoding="utf-8")
    text = text.replace("setpoint_latency_s = { uniform = [0.0, 1.0] }", "setpoint_latency_s = 0.0")
    text = text.replace("setpoint_loss = { uniform = [0.0, 0.3] }", "setpoint_loss = 0.0")
    text = text.replace("duration_s = 200.0", "duration_s = 120.0")
    path = tmp_path / "perfect-link.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _assert_same_figures(one: list, many: list, abs_m: float) -> None:
    """The thesis's figures of two runs of the same draws agree (distances to ``abs_m``, the rest exactly)."""
    for a, b in zip(one, many, strict=True):
        assert a.draws == b.draws
        fa, fb = a.figures["thesis"], b.figures["thesis"]
        assert fa is not None and fb is not None
        assert fb.rms_m == pytest.approx(fa.rms_m, abs=abs_m)
        assert fb.max_abs_m == pytest.approx(fa.max_abs_m, abs=abs_m)
        assert (fb.within_10cm, fb.settle_10cm_s, fb.settle_1cm_s) == (fa.within_10cm, fa.settle_10cm_s,
                                                                        fa.settle_1cm_s)


def test_montecarlo_batch_gives_the_one_by_one_figures(tmp_path: Path) -> None:
    """``run_montecarlo(batch=True)`` over two processes scores every run as the one-by-one thesis runs do."""
    table = mc.load_table(_perfect_link_table(tmp_path))
    one = mc.run_montecarlo(table, 6, 3, controllers=["thesis"])
    many = mc.run_montecarlo(table, 6, 3, jobs=2, controllers=["thesis"], batch=True)
    assert [r.index for r in many] == list(range(6))
    _assert_same_figures(one, many, 1e-9)


def test_cli_montecarlo_batch_flies_the_bundled_table(tmp_path: Path) -> None:
    """``cagetrack montecarlo --batch`` on the bundled table (its link's latency and loss drawn) flies every run
    and writes the figures the one-by-one thesis runs give."""
    import json

    from typer.testing import CliRunner

    from cagetrack.app.cli import app

    out = tmp_path / "mc.json"
    res = CliRunner().invoke(app, ["montecarlo", "--batch", "--runs", "3", "--seed", "2", "--json", str(out)])
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text(encoding="utf-8"))
    one = mc.run_montecarlo(mc.load_table(), 3, 2, controllers=["thesis"])
    assert any(r.draws["link.setpoint_latency_s"] > 0 for r in one)
    for m, r in zip(doc["missions"], one, strict=True):
        fig = r.figures["thesis"]
        assert fig is not None
        assert m["figures"]["thesis"]["rms_m"] == pytest.approx(fig.rms_m, abs=1e-9)


def test_batch_refuses_the_product_controller(tmp_path: Path) -> None:
    """The batch flies the thesis's controller only: asking it for the product's is refused."""
    table = mc.load_table(_perfect_link_table(tmp_path))
    with pytest.raises(BatchRefused, match="thesis"):
        mc.run_montecarlo(table, 2, 0, controllers=["product"], batch=True)


def test_batch_over_spawned_processes_scores_as_one_process(tmp_path: Path) -> None:
    """With another thread running (as the CLI's progress bar), the batch's two processes are spawned, never
    forked from the caller, and score every run as one process does (to 1e-12 m), in run order."""
    import threading

    from cagetrack.app.montecarlo import _batch_context

    table = mc.load_table(_perfect_link_table(tmp_path))
    stop = threading.Event()
    waiter = threading.Thread(target=stop.wait)
    waiter.start()
    try:
        assert _batch_context().get_start_method() == "spawn"
        many = mc.run_montecarlo(table, 5, 2, jobs=2, controllers=["thesis"], batch=True)
    finally:
        stop.set()
        waiter.join()
    one = mc.run_montecarlo(table, 5, 2, controllers=["thesis"], batch=True)
    assert [r.index for r in many] == list(range(5))
    _assert_same_figures(one, many, 1e-12)  # other chunks: the arrays' last bits may differ, nothing more


def test_cli_batch_over_two_processes_scores_as_the_one_by_one_runs(tmp_path: Path) -> None:
    """``cagetrack montecarlo TABLE --batch --jobs 2`` as a real command (its progress bar redrawn by hand, so its
    second process is forked) writes for every run the figures the one-by-one thesis runs give."""
    import json
    import subprocess
    import sys

    path = _perfect_link_table(tmp_path)
    out = tmp_path / "mc.json"
    subprocess.run([sys.executable, "-m", "cagetrack.app", "montecarlo", str(path), "--batch", "--runs", "8",
                    "--jobs", "2", "--seed", "4", "--json", str(out)], check=True, capture_output=True, timeout=300)
    doc = json.loads(out.read_text(encoding="utf-8"))
    one = mc.run_montecarlo(mc.load_table(path), 8, 4, controllers=["thesis"])
    assert [m["run"] for m in doc["missions"]] == list(range(8))
    for m, r in zip(doc["missions"], one, strict=True):
        fig = r.figures["thesis"]
        assert fig is not None
        assert m["figures"]["thesis"]["rms_m"] == pytest.approx(fig.rms_m, abs=1e-9)
        assert m["figures"]["thesis"]["within_10cm"] == fig.within_10cm


def test_latencies_on_a_steps_edge_are_delayed_as_the_delay_line_does(tmp_path: Path) -> None:
    """Latencies on and next to a step's edge (0.25 s, 0.5 s + 1e-9 s, exactly where the delay line's 1e-9 s
    tolerance decides) and none at all with loss: flown as arrays, each equals its one-by-one run to 1e-9 m."""
    from cagetrack.scenario import load_scenario

    table = _table()
    latency = [0.25, 0.5 + 1e-9, 0.0, 1.0, 0.125 - 1e-9]
    draws = [{**mc.draw_mission(table, 8, i), "link.setpoint_latency_s": lat, "link.setpoint_loss": 0.2}
             for i, lat in enumerate(latency)]
    batch = fly_batch(table, draws)
    assert not batch.unflown
    for i, d in enumerate(draws):
        one = mc.fly(load_scenario(mc.write_mission(tmp_path, table, d, f"edge-{i}")), "thesis")
        np.testing.assert_allclose(batch.depth_m[i], one.depth_m, rtol=0, atol=1e-9)


def test_the_steady_delay_shortcut_equals_the_delay_lines_comparisons() -> None:
    """What the vehicle receives (readings pushed, newest by each step), taken by the shortcut of a steady delay,
    equals the comparison-by-comparison way for 300 drawn latencies with 30 % loss and for latencies on edges."""
    from cagetrack.app.batch import _deliveries, _deliveries_exact

    rng = np.random.default_rng(1)
    t = np.arange(1200) * 0.125
    lat = np.concatenate([rng.uniform(0.0, 1.0, 300), [0.0, 0.25, 0.5 + 1e-9, 0.125 - 1e-9, 149.9, 200.0]])
    lost = rng.random((lat.size, 1200)) < 0.3
    fast, exact = _deliveries(lat, lost, t), _deliveries_exact(lat, lost, t)
    np.testing.assert_array_equal(fast[0], exact[0])
    np.testing.assert_array_equal(fast[1], exact[1])
    assert np.all(exact[1][-1] == -1) and np.any(exact[0][0])  # 200 s late: nothing ever arrives
