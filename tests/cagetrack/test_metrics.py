"""Tracking metrics: the hand-off is the vehicle's 'handoff' event, by the same rule for every reader."""

from __future__ import annotations

from cagetrack.metrics import TextEvent, handoff_time_s


def test_handoff_is_the_first_event_whose_first_word_is_handoff():
    """'handoff: ...' is the hand-off; texts that merely start with the letters or mention it are not."""
    events = [TextEvent(1.0, "mode mission"), TextEvent(2.0, "handoffs are counted"),
              TextEvent(3.0, "gate: handoff pending"), TextEvent(40.0, "handoff: depth hold -> cage tracking"),
              TextEvent(41.0, "handoff: again")]
    assert [e.kind for e in events[:4]] == ["mode", "handoffs", "gate", "handoff"]
    assert handoff_time_s(events) == 40.0


def test_no_handoff_event_is_none():
    """Without a handoff event there is no hand-off time."""
    assert handoff_time_s([TextEvent(5.0, "mode cage_tracking")]) is None
    assert handoff_time_s([]) is None


def test_settle_time_is_from_the_last_excursion_and_none_if_it_ends_outside():
    """|e| < 1 cm counts from the step after the last sample at or above 1 cm; an error ending outside never
    settles, one always inside settles at the first sample."""
    import numpy as np

    from cagetrack.metrics import tracking_metrics

    t = np.arange(10) * 0.5
    err = np.array([0.5, 0.005, 0.002, -0.01, 0.003, 0.0, -0.004, 0.001, 0.0, 0.0])  # -0.01 is not inside
    no_sat = np.zeros(10, dtype=bool)
    assert tracking_metrics(t, err, no_sat).settle_s == 2.0  # the step after t = 1.5 s
    err_end = err.copy()
    err_end[-1] = 0.02
    assert tracking_metrics(t, err_end, no_sat).settle_s is None
    assert tracking_metrics(t, np.full(10, 0.001), no_sat).settle_s == 0.0


def test_rms_peak_window_saturated_share_and_handoff():
    """RMS and peak |e| cover only the last window_s seconds, the saturated share counts steps, and the settle
    time after the hand-off is counted from it."""
    import numpy as np
    import pytest

    from cagetrack.metrics import tracking_metrics

    t = np.arange(0.0, 100.0, 0.125)
    err = np.where(t < 60.0, 1.0, 0.0) + np.where(t >= 60.0, 0.003 * np.sin(t), 0.0)
    sat = t < 25.0
    m = tracking_metrics(t, err, sat, handoff_s=40.0)
    last = t >= t[-1] - 40.0 + 1e-9
    assert last.sum() == 320  # 40 s at 8 Hz
    assert m.rms_last40_m == pytest.approx(float(np.sqrt(np.mean(err[last] ** 2))), rel=1e-12)
    assert m.peak_last40_m == pytest.approx(float(np.max(np.abs(err[last]))), rel=1e-12)
    assert m.peak_last40_m < 0.0031  # the 1 m error before 60 s is outside the window
    assert m.saturated_share == pytest.approx(0.25)
    assert m.settle_s == 60.0 and m.settle_after_handoff_s == 20.0
    assert tracking_metrics(t, err, sat).settle_after_handoff_s is None
    with pytest.raises(ValueError):
        tracking_metrics(np.array([]), np.array([]), np.array([], dtype=bool))
