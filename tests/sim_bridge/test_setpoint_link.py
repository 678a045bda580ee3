"""The [link] latency and loss on the sim bridge's cage link, over real UDP in lockstep (fake vehicle and ground)."""

from __future__ import annotations

import math

import numpy as np

from tests.sim_bridge.test_faults import DT_S, fly


def test_latency_holds_each_cage_reading_back_by_its_latency(tmp_path):
    """With 0.5 s latency the ground gets the readings stamped up to the end minus 0.5 s, none later; the trace's
    cage_m stays the true cage depth at every step."""
    run = fly(tmp_path, "[link]\nsetpoint_latency_s = 0.5\n", duration_s=3.0)
    assert run.code == 0
    n = int(round(3.0 / DT_S))
    stamps = sorted(set(run.cage_ms))
    assert stamps == [round(k * DT_S * 1000) for k in range(n - 4)]  # the last 4 steps' readings still held
    sc = run.node.sc
    np.testing.assert_array_equal(run.truth("cage_m"), [sc.cage.depth_m(k * DT_S) for k in range(n)])


def test_loss_drops_the_stated_share_of_cage_readings(tmp_path):
    """setpoint_loss = 0.4: the share of readings the ground never gets is 0.4 within 4 binomial deviations."""
    run = fly(tmp_path, "[link]\nsetpoint_loss = 0.4\nseed = 2\n", duration_s=10.0)
    assert run.code == 0
    n = int(round(10.0 / DT_S))
    got = set(run.cage_ms)
    assert got <= {round(k * DT_S * 1000) for k in range(n)}
    assert abs((n - len(got)) / n - 0.4) <= 4 * math.sqrt(0.4 * 0.6 / n)


def test_sim_bridge_trace_cage_is_the_true_jonswap_cage(tmp_path):
    """From the sim bridge, a jonswap cage's trace cage_m is its true depth at every step, and the readings the
    ground gets (no latency) carry every step's stamp."""
    run = fly(tmp_path, '[cage]\nmodel = "jonswap"\nhs_m = 0.6\ntp_s = 12.0\nseed = 5\n', duration_s=3.0)
    assert run.code == 0
    n = int(round(3.0 / DT_S))
    sc = run.node.sc
    np.testing.assert_array_equal(run.truth("cage_m"), [sc.cage.depth_m(k * DT_S) for k in range(n)])
    assert np.ptp(run.truth("cage_m")) > 0.01  # it moves
    assert sorted(set(run.cage_ms)) == [round(k * DT_S * 1000) for k in range(n)]
