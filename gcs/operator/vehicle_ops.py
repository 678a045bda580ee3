"""Operator operations on one vehicle over a :class:`gcs.operator.fleet_link.FleetLink` (standard MAVLink protocols).

Each function does one job and raises CagetrackError with what went wrong and what to do:
mode change (COMMAND_LONG DO_SET_MODE -> COMMAND_ACK, the STATUSTEXT reason when denied),
parameters (PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET -> PARAM_VALUE), missions
(MISSION_COUNT / MISSION_REQUEST_INT / MISSION_ITEM_INT / MISSION_ACK both ways, with
timeouts and retries; MISSION_CLEAR_ALL), and cage setpoints (SET_POSITION_TARGET_LOCAL_NED).
Missions are :class:`cagetrack.mission.MissionItem` s; their files are QGC WPL 110 (MAVProxy
``wp save``), read and written by pymavlink's mavwp (:func:`cagetrack.mission.read_wpl`,
:func:`cagetrack.mission.write_wpl`). The vehicle's reasons (STATUSTEXT, chunked or not) are
joined by :class:`cagetrack.messages.StatusTextAssembler`.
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
from cagetrack.mission import MissionItem, item_from_msg
from cagetrack.modes import Mode
from gcs.operator.fleet_link import FleetLink
from gcs.operator.mission_client import RETRIES, TIMEOUT_S, MissionUpload, mission_result_name

COMPID = mm.VEHICLE_COMPID


class _Reasons:
    """The texts a vehicle said (STATUSTEXT) during one operation: why it refused."""

    def __init__(self) -> None:
        self._asm = mm.StatusTextAssembler()
        self._texts: list[str] = []

    def add(self, m: Any) -> None:
        """Feed a frame (anything but a STATUSTEXT is ignored)."""
        if m.get_type() == "STATUSTEXT":
            self._texts += [t.text for t in self._asm.add(m)]

    def __bool__(self) -> bool:
        return bool(self._texts)

    def joined(self) -> str:
        """Every text so far, ``; ``-separated (one still in chunks: as far as it came)."""
        self._texts += [t.text for t in self._asm.flush()]
        return "; ".join(self._texts)


def _wait(link: FleetLink, sysid: int, pred: Callable[[Any], bool], timeout_s: float,
          texts: _Reasons | None = None) -> Any | None:
    """The first frame from ``sysid`` satisfying ``pred`` within ``timeout_s`` (STATUSTEXTs collected)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = link.recv(deadline - time.monotonic())
        if m is None or m.get_srcSystem() != sysid:
            continue
        if texts is not None:
            texts.add(m)
        if pred(m):
            return m
    return None


def set_mode(link: FleetLink, sysid: int, mode: str) -> str:
    """Change the vehicle's mode; returns the new mode's label. Denied: CagetrackError with the vehicle's reason."""
    target = Mode.parse(mode)
    texts = _Reasons()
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
        reason = texts.joined() or f"result {ack.result}"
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
            got[int(m.param_index)] = (mm.param_id(m), float(m.param_value))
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
    texts = _Reasons()
    for _attempt in range(RETRIES):
        link.send(mavlink.MAVLink_param_request_read_message(sysid, COMPID, name.encode(), -1), sysid)
        m = _wait(link, sysid, lambda m: m.get_type() == "PARAM_VALUE" and mm.param_id(m) == name, TIMEOUT_S,
                  texts)
        if m is not None:
            return float(m.param_value)
        if texts:
            break
    reason = texts.joined() or "no answer"
    raise CagetrackError(f"vehicle {sysid} has no parameter {name!r} ({reason}); list them with: cagetrack gcs "
                         "params list")


def param_set(link: FleetLink, sysid: int, name: str, value: float) -> float:
    """Set a parameter; returns the value the vehicle reports. Refused: CagetrackError with its reason."""
    if not math.isfinite(value):
        raise CagetrackError(f"{name} = {value} is not a finite number")
    texts = _Reasons()
    for _attempt in range(RETRIES):
        link.send(mavlink.MAVLink_param_set_message(sysid, COMPID, name.encode(), float(value),
                                                    mavlink.MAV_PARAM_TYPE_REAL32), sysid)
        m = _wait(link, sysid, lambda m: m.get_type() == "PARAM_VALUE" and mm.param_id(m) == name, TIMEOUT_S,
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
                             f"{texts.joined() or 'no reason given'}")
    raise CagetrackError(f"vehicle {sysid} did not answer PARAM_SET {name} ({texts.joined() or 'no answer'}); "
                         "check the name with: cagetrack gcs params list")


def param_set_all(link: FleetLink, sysid: int, values: dict[str, float],
                  progress: Callable[[int, int], None] | None = None) -> None:
    """Set several parameters, one PARAM_SET each, in passes: a value the vehicle refuses is tried again
    after the others, since a rule between parameters may need another set first (a file moving the
    depth window deeper sets DEPTH_MIN_M before DEPTH_MAX_M, refused until DEPTH_MAX_M is raised).
    Stops when a pass sets nothing, raising the first refusal left (CagetrackError with the vehicle's reason).
    """
    pending = dict(values)
    done = 0
    while pending:
        refused: dict[str, CagetrackError] = {}
        for name, value in pending.items():
            try:
                param_set(link, sysid, name, value)
            except CagetrackError as exc:
                refused[name] = exc
                continue
            done += 1
            if progress is not None:
                progress(done, len(values))
        if len(refused) == len(pending):
            raise next(iter(refused.values()))
        pending = {name: pending[name] for name in refused}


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


def mission_upload(link: FleetLink, sysid: int, items: list[MissionItem],
                   progress: Callable[[int, int], None] | None = None) -> None:
    """Upload a mission (we send; the vehicle requests each item); CagetrackError on refusal or timeout.

    A blocking loop around :class:`gcs.operator.mission_client.MissionUpload`: frames from
    the link go in, what it answers goes out, its time-outs are polled at its deadline.
    """
    up = MissionUpload(sysid, items, COMPID, TIMEOUT_S, RETRIES)
    link.send(up.start(time.monotonic()), sysid)
    texts = _Reasons()
    while not up.finished:
        m = link.recv(max(0.0, up.deadline_s() - time.monotonic()))
        now = time.monotonic()
        out = None
        if m is not None and m.get_srcSystem() == sysid:
            texts.add(m)
            out = up.feed(m, now)
            if out is not None and progress:
                progress(up.items_sent, len(up.items))
        if out is None:  # polled on every frame: telemetry keeps coming while the vehicle says nothing
            out = up.poll(now)
        if out is not None:
            link.send(out, sysid)
    if up.timed_out:
        raise CagetrackError(f"mission upload to vehicle {sysid} timed out after {RETRIES} retries")
    if not up.accepted:
        result = mission_result_name(up.result if up.result is not None else -1)
        raise CagetrackError(f"vehicle {sysid} refused the mission: {result}; {texts.joined()}".rstrip("; "))


def mission_download(link: FleetLink, sysid: int,
                     progress: Callable[[int, int], None] | None = None) -> list[MissionItem]:
    """Download the vehicle's mission (we request each item), acknowledging at the end.

    CagetrackError if an item is not one a :class:`cagetrack.mission.MissionItem` can be.
    """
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
    try:
        return [item_from_msg(m) for m in items]
    except CagetrackError as exc:
        raise CagetrackError(f"vehicle {sysid} holds a mission item this ground station cannot read: {exc}") from None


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
