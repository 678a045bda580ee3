"""The batch path (cagetrack.app.batch) against the single mission flown through the agent core."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from cagetrack.app import montecarlo as mc
from cagetrack.app.batch import BatchRefused, check_draws, fly_batch

RUNS = 200


def _table(duration_s: float = 150.0) -> mc.SeaStateTable:
    """The bundled table with a perfect setpoint link (what the batch flies) and 150 s missions."""
    t = mc.load_table()
    d = dict(t.dists)
    d["link"] = {k: mc.Dist("constant", (0.0,)) for k in ("setpoint_latency_s", "setpoint_loss")}
    d["mission"] = {**d["mission"], "duration_s": mc.Dist("constant", (duration_s,))}
    return dataclasses.replace(t, dists=d)


def test_batch_equals_the_one_by_one_runs_to_a_nanometre(tmp_path: Path) -> None:
    """200 drawn missions (sine and JONSWAP cages, noise, biases, coefficient errors) flown as arrays give the
    truth's depth of each mission flown alone through the agent core to 1e-9 m."""
    table = _table()
    draws = [mc.draw_mission(table, 11, i) for i in range(RUNS)]
    assert {d["cage.model"] for d in draws} == {"sine", "jonswap"}
    assert any(d["sensors.noise_scale"] > 0.5 for d in draws)
    batch = fly_batch(table, draws)
    for i in range(RUNS):
        _, sc = mc.mission_scenario(table, 11, i, tmp_path)
        one = mc.fly(sc, "thesis")
        np.testing.assert_array_equal(one.t_s, batch.t_s)
        np.testing.assert_allclose(batch.depth_m[i], one.depth_m, rtol=0, atol=1e-9)
        np.testing.assert_allclose(batch.cage_m[i], one.cage_m, rtol=0, atol=1e-9)
    # the missions really moved: tracking a moving cage, not resting at the surface
    assert np.all(np.ptp(batch.depth_m[:, -480:], axis=1) > 0.05)


def test_batch_refuses_a_setpoint_link_with_latency() -> None:
    """A draw with setpoint latency (the bundled table's link) is refused, naming the key."""
    table = mc.load_table()
    draws = [mc.draw_mission(table, 1, i) for i in range(3)]
    with pytest.raises(BatchRefused, match="link.setpoint_latency_s"):
        fly_batch(table, draws)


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


def test_cli_montecarlo_batch_refuses_the_bundled_table_with_latency() -> None:
    """``cagetrack montecarlo --batch`` on the bundled table (setpoint latency drawn) fails naming the key."""
    from typer.testing import CliRunner

    from cagetrack.app.cli import app

    res = CliRunner().invoke(app, ["montecarlo", "--batch", "--runs", "2"])
    assert res.exit_code != 0
    assert "link.setpoint_latency_s" in res.output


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
