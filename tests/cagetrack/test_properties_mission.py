"""Property-based tests of mission items: cagetrack.mission.MissionItem for any field values.

(MISSION_ITEM_INT decoding, mission_item_fields, is in tests/protocol/test_properties_frames.py; WPL files later.)
"""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from cagetrack.errors import CagetrackError
from cagetrack.mission import KINDS, MissionItem, thesis_mission

FAST = settings(max_examples=300, deadline=None)
any_float = st.floats(allow_nan=True, allow_infinity=True)


@FAST
@given(kind=st.one_of(st.sampled_from(KINDS), st.text(max_size=12)), duration_s=st.one_of(any_float, st.integers()),
       depth_m=st.one_of(any_float, st.integers(-(10**6), 10**6)))
def test_a_mission_item_is_valid_or_a_domain_error(kind: str, duration_s: float, depth_m: float):
    """Any kind, duration and depth: MissionItem is a known kind with a positive (possibly infinite) duration and a
    finite depth, or raises a CagetrackError; never another exception."""
    try:
        item = MissionItem(kind, duration_s, depth_m)
    except CagetrackError:
        assert (kind not in KINDS or math.isnan(duration_s) or duration_s <= 0 or not math.isfinite(depth_m))
        return
    assert item.kind in KINDS
    assert item.duration_s > 0 and not math.isnan(item.duration_s)
    assert math.isfinite(item.depth_m)


@FAST
@given(dive_depth_m=st.floats(-1e3, 1e3), handoff_s=any_float)
def test_the_thesis_mission_is_valid_or_a_domain_error(dive_depth_m: float, handoff_s: float):
    """thesis_mission for any depth and hand-off time: a depth hold then cage tracking, or a CagetrackError."""
    try:
        plan = thesis_mission(dive_depth_m, handoff_s)
    except CagetrackError:
        assert math.isnan(handoff_s) or handoff_s <= 0
        return
    assert [i.kind for i in plan] == ["hold_depth", "track_cage"]
    assert plan[0].duration_s == handoff_s and plan[0].depth_m == dive_depth_m
