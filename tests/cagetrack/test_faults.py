"""Live fault decoding (cagetrack.faults.decode_inject): bounds on what a control frame may start."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from cagetrack.faults import MAX_LATENCY_S, InjectRefused, decode_inject


@pytest.mark.parametrize("value", [MAX_LATENCY_S * 2, 1e9, math.inf, -0.1])
def test_a_live_latency_outside_its_bounds_is_denied(value):
    """A DELAYED injection beyond MAX_LATENCY_S (held datagrams are memory), infinite or negative is DENIED."""
    with pytest.raises(InjectRefused) as info:
        decode_inject(mavlink.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL, mavlink.FAILURE_TYPE_DELAYED, 0, value, 1.0)
    assert info.value.result == mavlink.MAV_RESULT_DENIED


def test_a_live_latency_within_bounds_starts_a_latency_fault():
    """A DELAYED injection of 0.5 s on instance 0 is a link_latency of 0.5 s on the hil link from now."""
    inj = decode_inject(mavlink.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL, mavlink.FAILURE_TYPE_DELAYED, 0, 0.5, 1.0)
    assert inj.fault is not None
    assert (inj.fault.kind, inj.fault.link, inj.fault.value, inj.fault.at_s) == ("link_latency", "hil", 0.5, 1.0)
