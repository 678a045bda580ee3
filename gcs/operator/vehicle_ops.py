"""Operator operations on one vehicle over a :class:`gcs.operator.fleet_link.FleetLink` (standard MAVLink protocols).

Each function does one job and raises CagetrackError with what went wrong and what to do:
mode change (COMMAND_LONG DO_SET_MODE -> COMMAND_ACK, the STATUSTEXT reason when denied),
parameters (PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE), missions
(MISSION_COUNT / MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ACK both ways, with
timeouts and retries; MISSION_CLEAR_ALL), and cage setpoints (SET_POSITION_TARGET_LOCAL_NED).
Mission files are QGC WPL 110 (MAVProxy ``wp save``), read and written by pymavlink's mavwp.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from cagetrack import messages as mm
from cagetrack.errors import CagetrackError
from cagetrack.modes import Mode
from gcs.operator.fleet_link import FleetLink

COMPID = mm.VEHICLE_COMPID
TIMEOUT_S = 1.5
RETRIES = 5


def _text(v: Any) -> str:
    if isinstance(v, bytes | bytearray):
        v = bytes(v).decode("utf-8", "replace")
    return str(v).rstrip("\x00")


def _add_text(texts: list[str], m: Any) -> None:
    """Append a STATUSTEXT's text; MAVLink 2 chunks (same ``id``, chunk_seq > 0) continue the previous text."""
    if getattr(m, "id", 0) and getattr(m, "chunk_seq", 0) > 0 and texts:
        texts[-1] += _text(m.text)
    else:
        texts.append(_text(m.text))


def _wait(link: FleetLink, sysid: int, pred: Callable[[Any], bool], timeout_s: float,
          texts: list[str] | None = None) -> Any | None:
    """The first frame from ``sysid`` satisfying ``pred`` within ``timeout_s`` (STATUSTEXTs collected)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = link.recv(deadline - time.monotonic())
        if m is None or m.get_srcSystem() != sysid:
            continue
        if texts is not None and m.get_type() == "STATUSTEXT":
            _add_text(texts, m)
        if pred(m):
            return m
    return None


def set_mode(link: FleetLink, sysid: int, mode: str) -> str:
    """Change the vehicle's mode; returns the new mode's label. Denied: CagetrackError with the vehicle's reason."""
    target = Mode.parse(mode)
    texts: list[str] = []
    for _attempt in range(RETRIES):
        link.send(mavlink.MAVLink_command_long_message(sysid, COMPID, mavlink.MAV_CMD_DO_SET_MODE, 0,
                                                      mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(target),
                                                      0, 0, 0, 0, 0), sysid)
        ack = _wait(link, sysid, lambda m: m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_DO_SET_MODE,
                    TIMEOUT_S, texts)
        if ack is None:
            continue
        if ack.result == mavlink.MAV_RESULT_ACCEPTED:
            return target.label
        _wait(link, sysid, lambda m: m.get_type() == "STATUSTEXT", 0.3, texts)  # the reason may follow the ACK
        reason = "; ".join(texts) or f"result {ack.result}"
        raise CagetrackError(f"vehicle {sysid} refused mode {target.label}: {reason}")
    raise CagetrackError(f"vehicle {sysid} did not acknowledge the mode change after {RETRIES} tries")


def param_list(link: FleetLink, sysid: int, progress: Callable[[int, int], None] | None = None) -> dict[str, float]:
    """Every parameter (name -> value), re-reading any index the stream missed."""
    link.send(mavlink.MAVLink_param_request_list_message(sysid, COMPID), sysid)
    got: dict[int, tuple[str, float]] = {}
    count = None
    retries = 0
    while True:
        m = _wait(link, sysid, lambda m: m.get_type() == "PARAM_VALUE", TIMEOUT_S)
        if m is not None:
            count = int(m.param_count)
            got[int(m.param_index)] = (_text(m.param_id), float(m.param_value))
            if progress:
                progress(len(got), count)
            if len(got) >= count:
                break
            continue
        if count is None:
            if retries >= RETRIES:
                raise CagetrackError(f"vehicle {sysid} sent no parameters (PARAM_REQUEST_LIST unanswered)")
            retries += 1
            link.send(mavlink.MAVLink_param_request_list_message(sysid, COMPID), sysid)
            continue
        missing = [i for i in range(count) if i not in got]
        if retries >= RETRIES:
            raise CagetrackError(f"vehicle {sysid}: {len(missing)} parameters never arrived (indices {missing[:8]})")
        retries += 1
        for i in missing:
            link.send(mavlink.MAVLink_param_request_read_message(sysid, COMPID, b"", i), sysid)
    return dict(got[i] for i in sorted(got))


def param_get(link: FleetLink, sysid: int, name: str) -> float:
    """One parameter's value (CagetrackError naming the parameter if the vehicle has none such)."""
    texts: list[str] = []
    for _attempt in range(RETRIES):
        link.send(mavlink.MAVLink_param_request_read_message(sysid, COMPID, name.encode(), -1), sysid)
        m = _wait(link, sysid, lambda m: m.get_type() == "PARAM_VALUE" and _text(m.param_id) == name, TIMEOUT_S,
                  texts)
        if m is not None:
            return float(m.param_value)
        if texts:
            break
    reason = "; ".join(texts) or "no answer"
    raise CagetrackError(f"vehicle {sysid} has no parameter {name!r} ({reason}); list them with: cagetrack gcs "
                         "params list")


def param_set(link: FleetLink, sysid: int, name: str, value: float) -> float:
    """Set a parameter; returns the value the vehicle reports. Refused: CagetrackError with its reason."""
    if not math.isfinite(value):
        raise CagetrackError(f"{name} = {value} is not a finite number")
    texts: list[str] = []
    for _attempt in range(RETRIES):
        link.send(mavlink.MAVLink_param_set_message(sysid, COMPID, name.encode(), float(value),
                                                    mavlink.MAV_PARAM_TYPE_REAL32), sysid)
        m = _wait(link, sysid, lambda m: m.get_type() == "PARAM_VALUE" and _text(m.param_id) == name, TIMEOUT_S,
                  texts)
        if m is None:
            if texts:
                break
            continue
        got = float(m.param_value)
        if abs(got - value) <= 1e-6 * max(1.0, abs(value)):
            return got
        _wait(link, sysid, lambda m: m.get_type() == "STATUSTEXT", 0.3, texts)
        raise CagetrackError(f"vehicle {sysid} refused {name} = {value:g} and kept {got:g}: "
                             f"{'; '.join(texts) or 'no reason given'}")
    raise CagetrackError(f"vehicle {sysid} did not answer PARAM_SET {name} ({'; '.join(texts) or 'no answer'}); "
                         "check the name with: cagetrack gcs params list")


def save_params(params: dict[str, float], path: Path) -> None:
    """Write a MAVProxy-style parameter file (``NAME VALUE`` per line)."""
    Path(path).write_text("".join(f"{k:<16} {v:.9g}\n" for k, v in params.items()))


def load_params(path: Path) -> dict[str, float]:
    """Read a parameter file written by :func:`save_params` (or MAVProxy: ``NAME VALUE``, # comments)."""
    p = Path(path)
    if not p.is_file():
        raise CagetrackError(f"parameter file not found: {p}")
    out: dict[str, float] = {}
    for n, line in enumerate(p.read_text().splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        if len(parts) != 2:
            raise CagetrackError(f"{p}:{n}: expected 'NAME VALUE', got {line!r}")
        try:
            out[parts[0]] = float(parts[1])
        except ValueError:
            raise CagetrackError(f"{p}:{n}: {parts[1]!r} is not a number") from None
    return out


def load_mission(path: Path) -> list[Any]:
    """Mission items (MISSION_ITEM_INT, target unset) from a QGC WPL 110 file, read by pymavlink's mavwp."""
    from pymavlink import mavutil, mavwp

    p = Path(path)
    if not p.is_file():
        raise CagetrackError(f"mission file not found: {p}; write one with: cagetrack gcs missions download FILE")
    mavutil.set_dialect("common")
    loader = mavwp.MAVWPLoader()
    try:
        loader.load(str(p))
    except Exception as exc:
        raise CagetrackError(f"{p}: not a QGC WPL 110 mission file ({exc})") from None
    items = []
    for i in range(loader.count()):
        w = loader.wp(i)
        items.append(mavlink.MAVLink_mission_item_int_message(
            0, 0, i, w.frame, w.command, w.current, w.autocontinue, w.param1, w.param2, w.param3, w.param4,
            int(w.x), int(w.y), w.z, mavlink.MAV_MISSION_TYPE_MISSION))
    if not items:
        raise CagetrackError(f"{p}: the mission has no items")
    return items


def save_mission(items: list[Any], path: Path) -> None:
    """Write mission items as QGC WPL 110 with pymavlink's mavwp."""
    from pymavlink import mavutil, mavwp

    mavutil.set_dialect("common")
    loader = mavwp.MAVWPLoader()
    for it in items:
        loader.add(it)
    loader.save(str(path))


def mission_upload(link: FleetLink, sysid: int, items: list[Any],
                   progress: Callable[[int, int], None] | None = None) -> None:
    """Upload a mission (we send; the vehicle requests each item); CagetrackError on refusal or timeout."""
    n = len(items)
    last = mavlink.MAVLink_mission_count_message(sysid, COMPID, n, mavlink.MAV_MISSION_TYPE_MISSION)
    link.send(last, sysid)
    retries = 0
    texts: list[str] = []
    while True:
        m = _wait(link, sysid, lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"),
                  TIMEOUT_S, texts)
        if m is None:
            if retries >= RETRIES:
                raise CagetrackError(f"mission upload to vehicle {sysid} timed out after {RETRIES} retries")
            retries += 1
            link.send(last, sysid)
            continue
        retries = 0
        if m.get_type() == "MISSION_ACK":
            if m.type == mavlink.MAV_MISSION_ACCEPTED:
                return
            name = mavlink.enums["MAV_MISSION_RESULT"][m.type].name if m.type in mavlink.enums["MAV_MISSION_RESULT"] \
                else str(m.type)
            raise CagetrackError(f"vehicle {sysid} refused the mission: {name}; {'; '.join(texts)}".rstrip("; "))
        if 0 <= m.seq < n:
            it = items[m.seq]
            last = mavlink.MAVLink_mission_item_int_message(
                sysid, COMPID, m.seq, it.frame, it.command, it.current, it.autocontinue, it.param1, it.param2,
                it.param3, it.param4, it.x, it.y, it.z, mavlink.MAV_MISSION_TYPE_MISSION)
            link.send(last, sysid)
            if progress:
                progress(m.seq + 1, n)


def mission_download(link: FleetLink, sysid: int, progress: Callable[[int, int], None] | None = None) -> list[Any]:
    """Download the vehicle's mission (we request each item), acknowledging at the end."""
    req = mavlink.MAVLink_mission_request_list_message(sysid, COMPID, mavlink.MAV_MISSION_TYPE_MISSION)
    count_msg = None
    for _attempt in range(RETRIES):
        link.send(req, sysid)
        count_msg = _wait(link, sysid, lambda m: m.get_type() == "MISSION_COUNT", TIMEOUT_S)
        if count_msg is not None:
            break
    if count_msg is None:
        raise CagetrackError(f"vehicle {sysid} did not answer MISSION_REQUEST_LIST")
    n = int(count_msg.count)
    items: list[Any] = []
    retries = 0
    while len(items) < n:
        seq = len(items)
        link.send(mavlink.MAVLink_mission_request_int_message(sysid, COMPID, seq, mavlink.MAV_MISSION_TYPE_MISSION),
                  sysid)
        def is_item(m: Any, s: int = seq) -> bool:
            return m.get_type() == "MISSION_ITEM_INT" and m.seq == s

        m = _wait(link, sysid, is_item, TIMEOUT_S)
        if m is None:
            retries += 1
            if retries > RETRIES:
                raise CagetrackError(f"mission download from vehicle {sysid}: item {seq} never arrived")
            continue
        retries = 0
        items.append(m)
        if progress:
            progress(len(items), n)
    link.send(mavlink.MAVLink_mission_ack_message(sysid, COMPID, mavlink.MAV_MISSION_ACCEPTED,
                                                  mavlink.MAV_MISSION_TYPE_MISSION), sysid)
    return items


def mission_clear(link: FleetLink, sysid: int) -> None:
    """MISSION_CLEAR_ALL, answered by MISSION_ACK."""
    for _attempt in range(RETRIES):
        link.send(mavlink.MAVLink_mission_clear_all_message(sysid, COMPID, mavlink.MAV_MISSION_TYPE_MISSION), sysid)
        m = _wait(link, sysid, lambda m: m.get_type() == "MISSION_ACK", TIMEOUT_S)
        if m is not None:
            if m.type != mavlink.MAV_MISSION_ACCEPTED:
                raise CagetrackError(f"vehicle {sysid} refused to clear its mission (result {m.type})")
            return
    raise CagetrackError(f"vehicle {sysid} did not acknowledge MISSION_CLEAR_ALL")
