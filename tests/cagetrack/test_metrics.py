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
