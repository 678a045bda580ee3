"""Rate limits: one line per kind per interval, the suppressed count said in the next line."""

from __future__ import annotations

from cagetrack.link import Inbox, Link
from cagetrack.ratelimit import OTHER, BadFrameMonitor, KindLimiter, more_since


def test_one_line_per_kind_per_second_and_the_next_says_how_many_were_suppressed():
    """1000 occurrences in 0.9 s give one line; the next, a second after the first, says 999 more since."""
    lim = KindLimiter(1.0)
    said = [lim.allow("bad_crc", 0.0009 * i) for i in range(1000)]
    assert said[0] == 0 and said[1:] == [None] * 999
    assert lim.allow("bad_crc", 1.001) == 999
    assert lim.allow("bad_crc", 1.5) is None
    assert more_since(999) == " (999 more since)" and more_since(0) == ""


def test_kinds_are_limited_apart():
    """A flood of one kind does not hold back the first line of another."""
    lim = KindLimiter(1.0)
    assert lim.allow("a", 0.0) == 0
    assert lim.allow("a", 0.1) is None
    assert lim.allow("b", 0.2) == 0


def test_a_burst_that_ends_is_counted_once_its_interval_is_over():
    """Suppressed lines with no later line of their kind are handed out by due() after the interval, once."""
    lim = KindLimiter(1.0)
    lim.allow("a", 0.0)
    for i in range(5):
        lim.allow("a", 0.1 + 0.01 * i)
    assert lim.due(0.5) == []
    assert lim.due(1.2) == [("a", 5)]
    assert lim.due(5.0) == [] and lim.suppressed() == 0


def test_network_chosen_kinds_share_one_key_beyond_max_keys():
    """Made-up kinds beyond max_keys are all counted under OTHER: memory stays bounded."""
    lim = KindLimiter(1.0, max_keys=4)
    for i in range(1000):
        lim.allow(f"kind{i}", 0.0)
    assert lim.key("kind999") == OTHER
    assert len(lim._tokens) <= 5


def test_bad_frames_of_a_flood_make_one_line_per_kind_per_second():
    """10,000 garbage datagrams polled every 10 ms over 0.5 s: one line, carrying the link and kind; the count
    of the others comes in the line after the interval."""
    inbox = Inbox(("ground",))
    link = Link("ground", inbox, 1, 1)
    mon = BadFrameMonitor({"ground": link}, inbox)
    lines = []
    for step in range(50):
        for _ in range(200):
            link._deliver(b"\x00garbage")
        lines += mon.poll(step * 0.01)
    assert len(lines) == 1
    name, line = lines[0]
    assert name == "ground" and "ground link: dropped bad frame: bad prefix" in line
    later = mon.poll(1.5)
    assert later == [("ground", "ground link: 9999 more dropped (bad_prefix) since")]


def test_during_a_flood_the_count_rides_on_the_next_line_not_on_a_separate_one():
    """A kind occurring every 10 ms for 3 s: due() says nothing while it goes on, and each allowed line after the
    first carries the count since the one before."""
    lim = KindLimiter(1.0)
    said = []
    for i in range(300):
        now = 0.01 * i
        assert lim.due(now) == []
        before = lim.allow("a", now)
        if before is not None:
            said.append(before)
    assert said[0] == 0 and len(said) == 3 and all(90 <= n <= 100 for n in said[1:])


def test_a_burst_of_a_few_goes_out_then_one_a_second():
    """With burst 5: five lines back to back, then one per second however many occur, the count carried."""
    lim = KindLimiter(1.0, burst=5)
    said = [(i, lim.allow("PARAM_SET", 0.001 * i)) for i in range(3000)]  # 3000 in 3 s
    allowed = [(i, n) for i, n in said if n is not None]
    assert [i for i, _ in allowed[:5]] == [0, 1, 2, 3, 4]
    assert len(allowed) == 5 + 2  # the tokens that came back at 1 s and at 2 s
    assert sum(n for _, n in allowed) + lim.suppressed() == 3000 - len(allowed)
