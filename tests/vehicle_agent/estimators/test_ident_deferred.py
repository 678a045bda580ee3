"""The cage-period identification off the control step: deferred, deterministic whatever the worker's speed."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

import vehicle_agent.estimators.cage as cage
from cagetrack.app.simulate import Trace, run_scenario
from cagetrack.scenario import load_scenario
from vehicle_agent.estimators.cage import IDENT_LAG_S, CageIdentifier


def _fly(monkeypatch: pytest.MonkeyPatch, speed: str) -> Trace:
    """The 0.7 s-latency, 30 %-loss product mission, over a 12 s cage (identified: the design is 20 s), 100 s,
    with the worker thread's fit either done at once (``instant``) or late for every result (``slow``)."""
    real_fit = cage.identify_periods
    real_start = CageIdentifier._start
    with monkeypatch.context() as m:
        if speed == "slow":
            def slow_fit(*args: object, **kwargs: object) -> object:
                time.sleep(0.03)  # past the 8 steps of IDENT_LAG_S flown faster than real time
                return real_fit(*args, **kwargs)  # type: ignore[arg-type]
            m.setattr(cage, "identify_periods", slow_fit)
        else:
            def start_and_finish(self: CageIdentifier, t_s: float) -> None:
                real_start(self, t_s)
                assert self._pending is not None
                self._pending[3].result()  # done before the next step
            m.setattr(CageIdentifier, "_start", start_and_finish)
        sc = load_scenario("at-sea-link")
        sc = dataclasses.replace(sc, cage=dataclasses.replace(sc.cage, period_s=12.0), duration_s=100.0,
                                 params={**sc.params, "CAGE_ID": 1, "CAGE_NFREQ": 1})
        return run_scenario(sc)


def test_the_identified_period_and_the_trace_do_not_depend_on_the_worker_speed(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A fit that is done at once and one that is late for every result give the same true depth at every step and
    the same identified periods, and the identification finds the cage's true 12 s period."""
    fast, slow = _fly(monkeypatch, "instant"), _fly(monkeypatch, "slow")
    assert np.array_equal(fast.depth_m, slow.depth_m)
    assert np.array_equal(fast.planes_rad, slow.planes_rad)
    ids = [[e for e in tr.events if "cage periods identified" in str(e)] for tr in (fast, slow)]
    assert [str(e) for e in ids[0]] == [str(e) for e in ids[1]]
    assert ids[0], "the 12 s cage was never identified"
    assert "12.00" in str(ids[0][-1])


def test_a_deferred_fit_applies_exactly_its_lag_after_it_started() -> None:
    """Polled every 1/8 s on a clean 12 s sine, the deferred identifier accepts the period IDENT_LAG_S after the
    in-step one would, and the same period (within 1 % of the truth)."""
    dt = 0.125
    now, later = CageIdentifier(), CageIdentifier(lag_s=IDENT_LAG_S)
    first: dict[str, float] = {}
    for k in range(int(40.0 / dt)):
        t = k * dt
        depth = 3.0 + 0.5 * math.sin(2.0 * math.pi * t / 12.0 + 0.3)
        for name, ident in (("now", now), ("later", later)):
            ident.add(depth, t)
            if ident.poll(t) and name not in first:
                first[name] = t
    assert first["later"] == pytest.approx(first["now"] + IDENT_LAG_S)
    assert later.periods_s is not None and now.periods_s is not None
    assert later.periods_s[0] == pytest.approx(12.0, rel=0.01)


def test_a_negative_lag_is_refused() -> None:
    """A negative deferral is out of range."""
    with pytest.raises(cage.OutOfRangeError):
        CageIdentifier(lag_s=-1.0)
