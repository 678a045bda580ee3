"""Live fault injection: MAV_CMD_INJECT_FAILURE to the sim bridge's control link, answered by COMMAND_ACK.

``cagetrack inject-failure UNIT TYPE`` (``docs/fault-injection.md`` maps units and types onto
the fault set). The sim bridge binds the control link (UDP: base port + 12; Zenoh:
``cagetrack/<sysid>/mavlink/ctl2sim``); this end sends the command, resending it until the
ACK comes, as MAVLink's command protocol does. With ``CAGETRACK_SIGNING_KEY`` naming a key file, the
command is signed and only a signed ACK is heard.
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

from cagetrack import messages as mm
from cagetrack import signing as sg
from cagetrack.errors import CagetrackError
from cagetrack.link import Inbox, open_links
from gcs.operator.fleet_link import KEY_ENV

mav = mm.mav

#: Names the CLI takes -> FAILURE_UNIT.
UNITS = {"depth": mav.FAILURE_UNIT_SENSOR_BARO, "pitch-rate": mav.FAILURE_UNIT_SENSOR_GYRO,
         "pitch": mav.FAILURE_UNIT_SENSOR_ACCEL, "depth-rate": mav.FAILURE_UNIT_SENSOR_VIO,
         "time": mav.FAILURE_UNIT_SENSOR_GPS, "link": mav.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL}
#: Names the CLI takes -> FAILURE_TYPE.
TYPES = {"ok": mav.FAILURE_TYPE_OK, "off": mav.FAILURE_TYPE_OFF, "stuck": mav.FAILURE_TYPE_STUCK,
         "garbage": mav.FAILURE_TYPE_GARBAGE, "wrong": mav.FAILURE_TYPE_WRONG, "slow": mav.FAILURE_TYPE_SLOW,
         "delayed": mav.FAILURE_TYPE_DELAYED, "intermittent": mav.FAILURE_TYPE_INTERMITTENT}
#: param3 names for the link unit.
INSTANCES = {"hil": 0, "cage": 1}
RESULTS = {v: k.removeprefix("MAV_RESULT_") for k, v in vars(mav).items()
           if k.startswith("MAV_RESULT_") and k != "MAV_RESULT_ENUM_END" and isinstance(v, int)}


def _code(name: str, table: dict[str, int], what: str) -> int:
    if name.lower() in table:
        return table[name.lower()]
    try:
        return int(name)
    except ValueError:
        raise CagetrackError(f"unknown {what} {name!r}; known: {', '.join(table)} (or the MAVLink number)") from None


def inject_failure(transport: str, unit: str, failure_type: str, instance: str = "0", value: float = math.nan,
                   sysid: int = mm.VEHICLE_SYSID, timeout_s: float = 5.0, override: str | None = None) -> str:
    """Send one INJECT_FAILURE to the sim bridge; the ACK's result name (``ACCEPTED``, ``UNSUPPORTED``, ...).

    Raises
    ------
    CagetrackError
        An unknown unit or type name, or no COMMAND_ACK within ``timeout_s``.
    """
    p1, p2 = _code(unit, UNITS, "failure unit"), _code(failure_type, TYPES, "failure type")
    p3 = _code(instance, INSTANCES, "instance")
    inbox = Inbox()
    links = open_links("injector", transport, inbox, {"control": (mm.GCS_SYSID, mm.GCS_COMPID)}, sysid,
                       {"control": override} if override else None)
    link = links["control"]
    try:
        key_path = os.environ.get(KEY_ENV)
        if key_path:  # a signing sim bridge takes only signed commands (docs/security.md)
            link.enable_signing(sg.SigningState(sg.read_key_file(Path(key_path))), sg.LINK_IDS["control"])
        end = time.monotonic() + timeout_s
        attempt = 0
        while time.monotonic() < end:
            # confirmation counts the resends: the sim bridge applies a command once (a lost ACK is answered again)
            link.send(mav.MAVLink_command_long_message(sysid, mm.SIM_COMPID, mav.MAV_CMD_INJECT_FAILURE,
                                                       min(attempt, 255), p1, p2, p3, value, 0, 0, 0))
            attempt += 1
            resend = time.monotonic() + 0.5
            while (now := time.monotonic()) < min(resend, end):
                r = inbox.get(min(resend, end) - now)
                if r is not None and r.msg.get_type() == "COMMAND_ACK" \
                        and r.msg.command == mav.MAV_CMD_INJECT_FAILURE:
                    return RESULTS.get(r.msg.result, str(r.msg.result))
        raise CagetrackError(f"no COMMAND_ACK from the sim bridge in {timeout_s:g} s (is it running on {transport}?)")
    finally:
        link.close()
