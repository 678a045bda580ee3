"""``cagetrack gcs signing ...``: make a key, and set it up on a vehicle (and its sim bridge) with SETUP_SIGNING.

The key travels in SETUP_SIGNING's payload, in the clear: do the set-up over a link you trust
(``docs/security.md``). The frame is never recorded (``.tlog``, dashboard) and the key never printed;
the key id (:func:`cagetrack.signing.key_id`) names it instead.
"""

from __future__ import annotations

import time
from pathlib import Path

from cagetrack import messages as mm
from cagetrack import signing as sg
from cagetrack.errors import CagetrackError
from cagetrack.link import Inbox, open_links

mav = mm.mav


def keygen(path: Path, force: bool = False, passphrase: str | None = None) -> str:
    """A new key (:func:`secrets.token_bytes`) in a new file of mode 0600; its key id.

    ``passphrase``: the key MAVProxy's ``signing setup``/``signing key PASSPHRASE`` derive from it
    (sha256 of the passphrase) instead of a random one, so MAVProxy talks to the vehicle with it.
    """
    key = sg.generate_key() if passphrase is None else sg.passphrase_key(passphrase)
    sg.write_key_file(path, key, overwrite=force)
    return sg.key_id(key)


def setup_vehicle(listen: str, vehicle: int, key_file: Path, wait_s: float = 10.0,
                  current_key_file: Path | None = None) -> str:
    """Send SETUP_SIGNING to ``vehicle`` until one of its heartbeats verifies with the new key; the key id.

    The SETUP_SIGNING frame is signed with ``current_key_file``'s key if given (a vehicle already
    signing takes it only so), else with the new key (a vehicle not yet signing takes any frame).

    Raises
    ------
    CagetrackError
        No heartbeat from the vehicle, or none signed with the new key within ``wait_s``.
    """
    from gcs.operator.fleet_link import open_fleet_link

    key = sg.read_key_file(key_file)
    sender = sg.SigningState(sg.read_key_file(current_key_file) if current_key_file else key)
    link = open_fleet_link(listen, signed=False)  # the vehicle may not sign yet: hear it either way
    try:
        link.wait_heartbeat(vehicle, wait_s)
        link.enable_signing(sender)
        verify = sg.SigningState(key)
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            link.send(sg.setup_signing_msg(vehicle, mm.VEHICLE_COMPID, key), vehicle)
            link.signing = verify  # from now on only frames signed with the new key are heard
            resend = time.monotonic() + 1.0
            while time.monotonic() < min(resend, end):
                m = link.recv(0.2)
                if m is not None and m.get_type() == "HEARTBEAT" and m.get_srcSystem() == vehicle:
                    return sg.key_id(key)
            link.signing = sender
        raise CagetrackError(f"vehicle {vehicle} sent no heartbeat signed with key {sg.key_id(key)} in "
                             f"{wait_s:g} s (signing with another key? give it with --current-key)")
    finally:
        link.close()


def setup_sim(transport: str, key_file: Path, sysid: int = mm.VEHICLE_SYSID, control: str | None = None,
              current_key_file: Path | None = None, repeats: int = 3) -> str:
    """SETUP_SIGNING to the sim bridge's control link (no answer is defined: sent ``repeats`` times); the key id."""
    key = sg.read_key_file(key_file)
    links = open_links("injector", transport, Inbox(), {"control": (mm.GCS_SYSID, mm.GCS_COMPID)}, sysid,
                       {"control": control} if control else None)
    link = links["control"]
    try:
        link.enable_signing(sg.SigningState(sg.read_key_file(current_key_file) if current_key_file else key),
                            sg.LINK_IDS["operator"])
        for _ in range(repeats):
            link.send(sg.setup_signing_msg(sysid, mm.SIM_COMPID, key))
            time.sleep(0.2)
    finally:
        link.close()
    return sg.key_id(key)
