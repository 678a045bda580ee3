"""STATUSTEXT chunks (MAVLink 2 id/chunk_seq) joined back into texts by the one assembler."""

from __future__ import annotations

from cagetrack import messages as mm

mav = mm.mavlink
LONG = ("mode cage_tracking refused: mission starts by tracking the cage but no setpoint came in the last 2 s; "
        "relay the cage depth first (cagetrack gcs setpoint relay)")


def _wire(msgs, sysid=1, compid=1):
    """Pack and parse again as the ground station sees the frames from (sysid, compid)."""
    tx, rx = mm.new_mav(sysid, compid), mm.new_mav(255, 190)
    out = []
    for m in msgs:
        out.extend(rx.parse_buffer(m.pack(tx)) or [])
    return out


def _texts(asm, msgs):
    return [t for m in msgs for t in asm.add(m)]


def test_long_text_split_by_statustext_msgs_joins_back():
    """A 150-byte text sent as chunks by statustext_msgs comes out whole, once, at its last chunk."""
    msgs = _wire(mm.statustext_msgs(LONG, "warning", 9))
    assert len(msgs) == 4 and [m.chunk_seq for m in msgs] == [0, 1, 2, 3]
    asm = mm.StatusTextAssembler()
    assert [asm.add(m) for m in msgs[:-1]] == [[], [], []]
    (st,) = asm.add(msgs[-1])
    assert st == mm.StatusText(1, 1, mav.MAV_SEVERITY_WARNING, LONG, True)
    assert asm.flush() == []


def test_text_of_exactly_50_bytes_ends_at_an_empty_chunk():
    """A chunk of exactly 50 bytes has more to follow: the empty chunk statustext_msgs adds ends the text."""
    text = "x" * 100
    msgs = _wire(mm.statustext_msgs(text, "info", 3))
    assert [len(mm.text_of(m)) for m in msgs] == [50, 50, 0]
    assert [t.text for t in _texts(mm.StatusTextAssembler(), msgs)] == [text]


def test_chunks_joined_before_the_wire_too():
    """Frames never packed (no NUL padding) follow the same rule: a chunk shorter than 50 bytes is the last."""
    (st,) = _texts(mm.StatusTextAssembler(), mm.statustext_msgs(LONG, "info", 4))
    assert st.text == LONG and st.complete


def test_utf8_split_across_chunks_joins_back():
    """A multi-byte character cut by the 50-byte chunking is whole again once the chunks are joined."""
    text = "a" * 49 + "σ depth 3 m"  # σ is 2 bytes: byte 50 ends chunk 0, byte 51 starts chunk 1
    (st,) = _texts(mm.StatusTextAssembler(), _wire(mm.statustext_msgs(text, "info", 5)))
    assert st.text == text


def test_id_0_is_a_single_chunk_text():
    """A short text (id 0) is complete at once, even with the chunk_seq a careless sender left in it."""
    (short,) = _wire(mm.statustext_msgs("handoff", "notice", 12))
    assert short.id == 0
    asm = mm.StatusTextAssembler()
    assert asm.add(short) == [mm.StatusText(1, 1, mav.MAV_SEVERITY_NOTICE, "handoff", True)]
    odd = _wire([mav.MAVLink_statustext_message(mav.MAV_SEVERITY_INFO, b"x" * 50, 0, 3)])[0]
    assert [t.text for t in asm.add(odd)] == ["x" * 50]
    assert asm.flush() == []


def test_interleaved_senders_are_kept_apart():
    """Two senders with the same id, chunks interleaved, each get their own text back."""
    a = _wire(mm.statustext_msgs(LONG, "info", 1), sysid=1, compid=1)
    b_text = "sim bridge: " + "the cage sensor is late by 0.8 s, holding the last reading"
    b = _wire(mm.statustext_msgs(b_text, "warning", 1), sysid=2, compid=1)
    c = _wire(mm.statustext_msgs(b_text, "warning", 1), sysid=1, compid=220)  # same vehicle, other component
    frames = [f for trio in zip(a, b + [None] * 4, c + [None] * 4, strict=False) for f in trio if f is not None]
    got = {(t.sysid, t.compid): t.text for t in _texts(mm.StatusTextAssembler(), frames)}
    assert got == {(1, 1): LONG, (2, 1): b_text, (1, 220): b_text}


def test_a_lost_middle_chunk_is_marked_and_the_rest_kept():
    """A chunk lost in the middle: the text still completes, the gap marked, complete False."""
    msgs = _wire(mm.statustext_msgs(LONG, "warning", 2))
    (st,) = _texts(mm.StatusTextAssembler(), [msgs[0], msgs[2], msgs[3]])
    raw = LONG.encode()
    assert st.text == raw[:50].decode() + mm.LOST_CHUNK_MARK + raw[100:].decode()
    assert not st.complete


def test_a_lost_first_chunk_is_marked():
    """Chunks heard from the middle of a text on: the text is what came, marked as missing its start."""
    msgs = _wire(mm.statustext_msgs(LONG, "warning", 2))
    (st,) = _texts(mm.StatusTextAssembler(), msgs[1:])
    assert st.text == "... " + LONG.encode()[50:].decode() and not st.complete


def test_a_lost_last_chunk_is_flushed_by_the_next_text():
    """The last chunk lost: the sender's next text (chunked or id 0) flushes it, marked, then is read as usual."""
    first = _wire(mm.statustext_msgs(LONG, "warning", 5))[:-1]
    second = _wire(mm.statustext_msgs("x" * 60, "info", 6))
    third = _wire(mm.statustext_msgs(LONG, "warning", 7))[:-1]
    fourth = _wire(mm.statustext_msgs("mode depth_hold", "info", 8))
    got = _texts(mm.StatusTextAssembler(), first + second + third + fourth)
    cut = LONG.encode()[:150].decode() + " ..."
    assert [t.text for t in got] == [cut, "x" * 60, cut, "mode depth_hold"]
    assert [t.complete for t in got] == [False, True, False, True]


def test_flush_hands_out_a_text_in_progress():
    """flush() returns what a sender said so far, and nothing twice."""
    asm = mm.StatusTextAssembler()
    _texts(asm, _wire(mm.statustext_msgs(LONG, "error", 8))[:2])
    (st,) = asm.flush()
    assert st.text == LONG[:100] + " ..." and st.severity == mav.MAV_SEVERITY_ERROR and not st.complete
    assert asm.flush() == []


def test_a_repeated_chunk_is_ignored():
    """A chunk received twice (a duplicated datagram) is joined once."""
    msgs = _wire(mm.statustext_msgs(LONG, "info", 11))
    (st,) = _texts(mm.StatusTextAssembler(), [msgs[0], msgs[1], msgs[1], msgs[2], msgs[3]])
    assert st.text == LONG and st.complete


def test_texts_in_progress_from_many_senders_stay_bounded():
    """First chunks of 1000 texts from 1000 components: at most max_senders are held, the oldest flushed as
    incomplete; nothing is lost silently."""
    asm = mm.StatusTextAssembler(max_senders=8)
    first = mm.statustext_msgs(LONG, "warning", 3)[0]
    flushed = []
    for i in range(1000):
        flushed += _texts(asm, _wire([first], sysid=1 + i // 250, compid=i % 250))
    assert len(asm._pending) == 8
    assert len(flushed) == 992 and not any(t.complete for t in flushed)
    assert len(asm.flush()) == 8
