"""The [link] latency and loss on the cage-setpoint path of the in-process run: what the vehicle core receives."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cagetrack.app.simulate import run_scenario
from cagetrack.scenario import load_scenario
from cagetrack.setpoint_link import SetpointDelay
from vehicle_agent.step import StepRunner


def fly_recording(tmp_path: Path, link: str) -> tuple[list, Any]:
    """Run a short cage-tracking scenario in process; every (step time, setpoint) the vehicle core was given."""
    path = tmp_path / "link.toml"
    path.write_text(f'[scenario]\nduration_s = 60\n[control]\nmode = "cage_tracking"\n[link]\n{link}\n')
    sc = load_scenario(path)
    got: list = []
    original = StepRunner.step

    def spy(self, sample, setpoint=None):
        got.append((sample.t_s, setpoint))
        return original(self, sample, setpoint)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(StepRunner, "step", spy)
        run_scenario(sc)
    return got, sc


def test_latency_delivers_each_reading_its_latency_late_with_its_own_stamp(tmp_path):
    """With 0.5 s latency the setpoint given at step t is the true cage at t - 0.5 s, stamped then; none before."""
    got, sc = fly_recording(tmp_path, "setpoint_latency_s = 0.5")
    for t, sp in got:
        if t < 0.5 - 1e-9:
            assert sp is None
        else:
            assert sp.stamp_s == pytest.approx(t - 0.5, abs=1e-9)
            assert sp.depth_m == sc.cage.depth_m(sp.stamp_s)


def test_loss_drops_the_stated_share_of_readings(tmp_path):
    """setpoint_loss = 0.3: the share of steps without a setpoint is 0.3 within 4 binomial standard deviations;
    the readings that arrive are on time and true."""
    got, sc = fly_recording(tmp_path, "setpoint_loss = 0.3\nseed = 4")
    n = len(got)
    missing = sum(sp is None for _, sp in got)
    assert abs(missing / n - 0.3) <= 4 * math.sqrt(0.3 * 0.7 / n)
    for t, sp in got:
        if sp is not None:
            assert sp.stamp_s == t and sp.depth_m == sc.cage.depth_m(t)


def test_the_seed_repeats_the_losses(tmp_path):
    """The same [link] seed loses the same readings; another seed others."""
    runs = [fly_recording(tmp_path, f"setpoint_loss = 0.5\nseed = {s}")[0] for s in (1, 1, 2)]
    masks = [np.array([sp is None for _, sp in r]) for r in runs]
    np.testing.assert_array_equal(masks[0], masks[1])
    assert not np.array_equal(masks[0], masks[2])


def test_delay_line_refuses_bad_settings_and_keeps_order():
    """A negative latency or a loss outside [0, 1] is refused; readings leave oldest first at stamp + latency."""
    from cagetrack.errors import NonFiniteInputError, OutOfRangeError

    for bad in ((-0.1, 0.0), (0.0, 1.5), (math.nan, 0.0)):
        with pytest.raises((OutOfRangeError, NonFiniteInputError)):
            SetpointDelay(*bad)
    d: SetpointDelay[int] = SetpointDelay(0.25)
    d.offer(0.0, 0)
    d.offer(0.125, 1)
    assert d.due(0.125) == []
    assert d.due(0.375) == [0, 1]
