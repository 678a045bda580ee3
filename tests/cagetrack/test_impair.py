"""Link impairment on a schedule clock: cut, loss, duplicate, reorder and latency act on datagrams as declared."""

from __future__ import annotations

from cagetrack.faults import REORDER_HOLD_S, Fault
from cagetrack.impair import Impairment


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def wire(kind: str, value: float | None = None, at_s: float = 1.0, for_s: float | None = 1.0, seed: int = 0):
    clock = Clock()
    out: list[bytes] = []
    imp = Impairment([Fault(kind, at_s, for_s, value=value, link="hil")], clock, seed)
    return imp, clock, out


def send(imp: Impairment, out: list[bytes], data: bytes) -> None:
    imp.outgoing(data, out.append)


def test_cut_drops_inside_its_window_only():
    """link_cut: a datagram sent on [at_s, at_s + for_s) is dropped; before and after it passes."""
    imp, clock, out = wire("link_cut")
    for t, d in ((0.9, b"a"), (1.0, b"b"), (1.9, b"c"), (2.0, b"d")):
        clock.t = t
        send(imp, out, d)
    assert out == [b"a", b"d"] and imp.dropped == 2


def test_duplicate_passes_each_datagram_twice():
    """link_duplicate: each datagram in the window is passed on twice, in order."""
    imp, clock, out = wire("link_duplicate", at_s=0.0)
    send(imp, out, b"a")
    send(imp, out, b"b")
    assert out == [b"a", b"a", b"b", b"b"]


def test_reorder_swaps_adjacent_datagrams_and_releases_a_lone_one():
    """link_reorder: 1 2 3 4 leave as 2 1 4 3; a last one with no successor leaves after REORDER_HOLD_S."""
    imp, clock, out = wire("link_reorder", at_s=0.0, for_s=None)
    for d in (b"1", b"2", b"3", b"4", b"5"):
        send(imp, out, d)
    assert out == [b"2", b"1", b"4", b"3"]
    clock.t = REORDER_HOLD_S - 0.01
    imp.poll()
    assert out[-1] == b"3"
    clock.t = REORDER_HOLD_S
    imp.poll()
    assert out == [b"2", b"1", b"4", b"3", b"5"] and imp.held == 0


def test_latency_holds_each_datagram_for_the_declared_clock_time_both_ways():
    """link_latency 0.25 s: outgoing and incoming datagrams leave at their time + 0.25 s, in order, not before."""
    imp, clock, out = wire("link_latency", value=0.25, at_s=0.0, for_s=None)
    got: list[bytes] = []
    send(imp, out, b"a")
    imp.incoming(b"x", lambda d: got.append(d) or 1)
    clock.t = 0.125
    send(imp, out, b"b")
    assert out == [] and got == []
    clock.t = 0.249
    imp.poll()
    assert out == []
    clock.t = 0.25
    imp.poll()
    assert out == [b"a"] and got == [b"x"]
    clock.t = 0.375
    imp.poll()
    assert out == [b"a", b"b"]


def test_loss_drops_the_declared_share_with_a_seeded_draw():
    """link_loss 0.3: about 30 % of 4000 datagrams are lost; the same seed loses the same ones."""
    runs = []
    for _ in range(2):
        imp, clock, out = wire("link_loss", value=0.3, at_s=0.0, for_s=None, seed=7)
        for i in range(4000):
            send(imp, out, i.to_bytes(2, "big"))
        runs.append(out)
    share = 1 - len(runs[0]) / 4000
    assert 0.27 < share < 0.33, share
    assert runs[0] == runs[1]


def test_live_fault_added_acts_at_once():
    """A fault added later (live injection) acts on the next datagram."""
    clock = Clock()
    out: list[bytes] = []
    imp = Impairment([], clock)
    send(imp, out, b"a")
    imp.add(Fault("link_cut", 0.0, None, link="hil"))
    send(imp, out, b"b")
    assert out == [b"a"]
