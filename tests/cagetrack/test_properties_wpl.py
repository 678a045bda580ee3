"""Property-based tests of QGC WPL 110 mission files: cagetrack.mission.read_wpl and write_wpl for any file text.

The file format is MAVProxy's ``wp save`` (pymavlink mavwp): a ``QGC WPL 110`` header line, then one line per item
with 12 whitespace-separated columns ``seq current frame command p1 p2 p3 p4 x y z autocontinue``; ``#`` lines are
comments. An item is ours when its command is one of cagetrack.messages.MISSION_CMDS and its frame is
MAV_FRAME_LOCAL_NED (1).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from cagetrack.errors import CagetrackError
from cagetrack.messages import MISSION_CMDS
from cagetrack.mission import KINDS, WPL_HEADER, MissionItem, read_wpl, write_wpl

FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# One column: a number of any kind, or text that is not one.
_number = st.one_of(
    st.integers(-(10**40), 10**40).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["nan", "-inf", "inf", "1e400", "-1e400", "0x10", "1_0", "", "--1", "1.2.3", "\u0661"]),
    st.text(alphabet=st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=6),
)
_ours = st.tuples(st.integers(0, 5).map(str), st.sampled_from(["0", "1"]), st.sampled_from(["1", "0", "3", "8"]),
                  st.sampled_from([str(c) for c in MISSION_CMDS.values()] + ["16", "0", "99999"]),
                  *[_number] * 7, st.sampled_from(["1", "0"]))
_line = st.one_of(
    _ours.map("\t".join),
    st.lists(_number, min_size=0, max_size=14).map(" ".join),
    st.text(max_size=30).map(lambda s: "#" + s),
    st.text(max_size=40),
)
_header = st.one_of(st.just(WPL_HEADER), st.sampled_from(["QGC WPL 100", "QGC WPL PB 110", "", "qgc wpl 110",
                                                          WPL_HEADER + " x"]), st.text(max_size=20))


def _file(tmp: str, text: str | bytes) -> Path:
    p = Path(tmp) / "plan.waypoints"
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8", errors="surrogatepass")
    return p


def _check_read(p: Path) -> None:
    """read_wpl of ``p`` is a non-empty list of valid MissionItem or a CagetrackError naming ``p``."""
    try:
        items = read_wpl(p)
    except CagetrackError as exc:
        assert str(p) in str(exc), f"error does not name the file: {exc}"
        return
    assert isinstance(items, list) and items
    for it in items:
        assert isinstance(it, MissionItem) and it.kind in KINDS
        assert it.duration_s > 0 and math.isfinite(it.depth_m)


@FAST
@given(header=_header, lines=st.lists(_line, max_size=6), eol=st.sampled_from(["\n", "\r\n"]))
@example(header=WPL_HEADER, lines=["0\t1\t1\t19\tnan\t0\t0\t0\t0\t0\t3\t1"], eol="\n")
@example(header=WPL_HEADER, lines=["0\t1\t1\t19\t1e400\t0\t0\t0\t0\t0\t3\t1"], eol="\n")
@example(header=WPL_HEADER, lines=["0\t1\t1\t19\t40\t0\t0\t0\t0\t0\tinf\t1"], eol="\n")
@example(header=WPL_HEADER, lines=["0\t1\t3\t19\t40\t0\t0\t0\t0\t0\t3\t1"], eol="\n")
@example(header=WPL_HEADER, lines=["0\t1\t1\t19\t40\t0\t0\t0\t0\t0\t3"], eol="\n")
@example(header=WPL_HEADER, lines=[], eol="\n")
def test_any_file_text_is_mission_items_or_a_domain_error_naming_the_file(header: str, lines: list[str], eol: str):
    """Any header and lines (wrong column counts, non-numbers, NaN, huge numbers, unknown commands and frames):
    read_wpl returns valid MissionItems or raises a CagetrackError naming the file, never another exception."""
    with tempfile.TemporaryDirectory() as tmp:
        _check_read(_file(tmp, eol.join([header, *lines]) + eol))


@FAST
@given(data=st.binary(max_size=200), header=st.booleans())
@example(data=b"0\t1\t1\t19\t40\t0\t0\t0\t0\t0\t3\t1\n\xff\xfe\n", header=True)
def test_any_file_bytes_are_mission_items_or_a_domain_error_naming_the_file(data: bytes, header: bool):
    """Any bytes (not UTF-8, NUL, after a valid header or not): mission items or a CagetrackError naming the file."""
    with tempfile.TemporaryDirectory() as tmp:
        _check_read(_file(tmp, (WPL_HEADER.encode() + b"\n" if header else b"") + data))


def test_a_missing_file_is_a_domain_error_naming_it(tmp_path: Path):
    """A path with no file behind it is a CagetrackError naming that path."""
    p = tmp_path / "none.waypoints"
    try:
        read_wpl(p)
    except CagetrackError as exc:
        assert str(p) in str(exc)
    else:
        raise AssertionError("read_wpl of a missing file returned")


def test_a_foreign_frame_or_command_is_refused_not_misread(tmp_path: Path):
    """A LOITER_TIME item in a global frame (z an altitude) and a NAV_WAYPOINT item are refused, each error naming
    the file and the item index."""
    for frame, cmd in ((mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_CMD_NAV_LOITER_TIME),
                       (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_CMD_NAV_WAYPOINT)):
        p = tmp_path / f"f{frame}c{cmd}.waypoints"
        p.write_text(f"{WPL_HEADER}\n0\t1\t1\t20\t0\t0\t0\t0\t0\t0\t0\t1\n1\t0\t{frame}\t{cmd}\t5\t0\t0\t0\t0\t0\t3\t1\n")
        try:
            read_wpl(p)
        except CagetrackError as exc:
            assert str(p) in str(exc) and "mission item 1" in str(exc)
        else:
            raise AssertionError(f"frame {frame} command {cmd} was read as one of ours")


# A valid plan: any kinds, positive durations (finite or inf), finite depths (hold_depth carries one).
_duration = st.one_of(st.just(math.inf), st.floats(min_value=0.0, exclude_min=True, allow_infinity=False))
_item = st.builds(lambda kind, d, z: MissionItem(kind, d, z if kind == "hold_depth" else 0.0),
                  st.sampled_from(KINDS), _duration, st.floats(allow_nan=False, allow_infinity=False))


@FAST
@given(plan=st.lists(_item, min_size=1, max_size=8))
@example(plan=[MissionItem("hold_depth", 1e-7, 3.0)])
@example(plan=[MissionItem("track_cage", 0.1 + 0.2, 0.0), MissionItem("hold_depth", 40.0, -1e-300)])
@example(plan=[MissionItem("hold_depth", 5e-324, 1.7976931348623157e308)])
def test_write_then_read_round_trips_any_valid_plan_exactly(plan: list[MissionItem]):
    """write_wpl then read_wpl gives back exactly the plan written (every kind, duration and depth bit for bit)."""
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "plan.waypoints"
        write_wpl(plan, p)
        assert p.read_text().splitlines()[0] == WPL_HEADER
        assert read_wpl(p) == plan
