"""MAVLink 2 signing over real processes: the key set up by `cagetrack gcs signing setup`, forged, unsigned,
MAVLink 1 and replayed frames refused, the real ground station never locked out, the signed mission flown."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from cagetrack import signing as sg
from cagetrack.app.simulate import run_scenario
from cagetrack.link import key as zkey
from gcs.station.demo import read_trace
from gcs.station.launch import free_port, start_system, transport_string
from tests.conftest import short_sea_trial

OTHER_KEY = bytes(range(101, 133))


class Stranger:
    """A Zenoh client on the vehicle's network: publishes on gcs2veh and captures what is published there."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.captured: list[bytes] = []
        self._lock = threading.Lock()
        self.pub = self.session.declare_publisher(zkey(1, "gcs2veh"))
        self.sub = self.session.declare_subscriber(zkey(1, "gcs2veh"), self._on)

    def _on(self, sample) -> None:
        with self._lock:
            self.captured.append(bytes(sample.payload.to_bytes()))

    def send(self, data: bytes) -> None:
        self.pub.put(data)

    def find(self, pred) -> bytes:
        """The first captured frame whose decoded message satisfies ``pred``."""
        parser = mavlink.MAVLink(None)
        with self._lock:
            frames = list(self.captured)
        for f in frames:
            try:
                m = parser.decode(bytearray(f))
            except mavlink.MAVError:
                continue
            if pred(m):
                return f
        raise AssertionError("no such frame captured")

    def close(self) -> None:
        self.sub.undeclare()
        self.pub.undeclare()
        self.session.close()


def param_set(name: str, value: float) -> mavlink.MAVLink_param_set_message:
    return mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32)


def param_values(system, name: str) -> list[float]:
    return [ev["value"] for ev in system.events() if ev.get("event") == "param" and ev.get("name") == name]


def key_leaks(root: Path, key: bytes, extra: list[str]) -> list[str]:
    """Files under ``root`` (and texts) holding the key's bytes or its hex."""
    needles = [key, key.hex().encode(), key.hex().upper().encode()]
    hits = [str(p) for p in root.rglob("*") if p.is_file() and any(n in p.read_bytes() for n in needles)]
    hits += [f"text {i}" for i, t in enumerate(extra) if any(n in t.encode() for n in needles)]
    return hits


@pytest.mark.timeout(300)
def test_signed_system_refuses_forged_frames_never_locks_out_the_ground_station_and_flies(tmp_path, systems):
    """After `gcs signing setup`, a stranger's unsigned, MAVLink 1, forged max-timestamp and replayed frames change
    nothing (parameters read back, counts in the agent's log), the ground station's next commands are taken, the
    signed mission equals the in-process run, and the key is in no log, .tlog, .rrd or event of the run."""
    key_path = tmp_path / "keys" / "signing.key"
    sg.write_key_file(key_path, sg.generate_key())
    key = sg.read_key_file(key_path)
    scenario = short_sea_trial(tmp_path)
    out = tmp_path / "run"
    transport = transport_string("zenoh")
    agent_state = tmp_path / "state" / "agent"
    system = start_system(transport, out, str(scenario), sim=False,
                          gcs_args=("--dashboard", "record", "--signing-key", str(key_path)),
                          agent_args=("--state-dir", str(agent_state), "--startup-timeout", "180"))
    systems.append(system)

    # the operator sets the key up on the (unsigned) vehicle, beside the running ground station
    op = subprocess.run([sys.executable, "-m", "cagetrack.app", "gcs", "signing", "setup", str(key_path),
                         "--listen", transport + "?listen=0", "--wait", "30"],
                        capture_output=True, text=True, timeout=120)
    assert op.returncode == 0, op.stdout + op.stderr
    assert sg.read_key_file(agent_state / sg.KEY_FILE) == key
    assert (agent_state / sg.KEY_FILE).stat().st_mode & 0o777 == 0o600
    system.wait_event(lambda ev: ev.get("event") == "mode", 60.0, "the signed vehicle's heartbeat at the gcs")
    system.send("signing-setup")  # the station's own SETUP_SIGNING (same key): its bytes must stay out of its files
    system.wait_event(lambda ev: ev.get("event") == "signing_setup", 30.0, "signing-setup")

    stranger = Stranger(transport.removeprefix("zenoh:"))
    time.sleep(0.5)  # its declarations reach the listening peer before it publishes
    try:
        plain = mavlink.MAVLink(None, 255, 190)  # claims to be the ground station
        stranger.send(bytes(param_set("MIS_DEPTH_M", 8.0).pack(plain)))
        stranger.send(bytes(mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0).pack(plain)))
        stranger.send(bytes(param_set("MIS_DEPTH_M", 8.0).pack(plain, force_mavlink1=True)))
        forger = mavlink.MAVLink(None, 255, 190)
        forger.signing.secret_key, forger.signing.sign_outgoing = OTHER_KEY, True
        forger.signing.link_id, forger.signing.timestamp = sg.LINK_IDS["ground"], sg.MAX_TIMESTAMP
        stranger.send(bytes(param_set("MIS_DEPTH_M", 8.0).pack(forger)))  # the ground station's stream, max time
        time.sleep(1.0)
        system.send("param-set FS_GCS_TIMEOUT 6")  # the real station's next command, after the forged frame
        system.wait_event(lambda ev: ev.get("event") == "param" and ev.get("value") == 6.0, 30.0, "FS_GCS_TIMEOUT 6")
        system.send("param-set FS_GCS_TIMEOUT 5")
        system.wait_event(lambda ev: ev.get("event") == "param" and ev.get("value") == 5.0, 30.0, "FS_GCS_TIMEOUT 5")
        captured = stranger.find(lambda m: m.get_type() == "PARAM_SET" and m.param_value == 6.0)
        assert captured[2] & mavlink.MAVLINK_IFLAG_SIGNED  # the station signs
        stranger.send(captured)  # replayed: would set 6 again
        time.sleep(1.0)
    finally:
        stranger.close()
    system.send("param-get FS_GCS_TIMEOUT")
    system.send("param-get MIS_DEPTH_M")
    system.wait_event(lambda ev: ev.get("event") == "param" and ev.get("name") == "MIS_DEPTH_M", 30.0, "MIS_DEPTH_M")
    assert param_values(system, "FS_GCS_TIMEOUT") == [6.0, 5.0, 5.0]  # no replayed 6
    assert param_values(system, "MIS_DEPTH_M") == [3.0]  # no stranger's 8

    # the sim bridge, provisioned with the key, flies the mission signed
    sim_state = tmp_path / "state" / "sim"
    with open(system.log_path("sim"), "w") as log:
        system.procs["sim"] = subprocess.Popen(
            [sys.executable, "-m", "cagetrack.app", "sim-bridge", str(scenario), "--link", transport, "--trace",
             str(system.trace_path), "--signing-key", str(key_path), "--state-dir", str(sim_state)],
            stdout=log, stderr=log, stdin=subprocess.DEVNULL, start_new_session=True)
    assert system.wait_sim(180.0) == 0
    codes = system.close()
    assert codes["agent"] == 0 and codes["gcs"] == 0
    ref = run_scenario(scenario)
    tr = read_trace(system.trace_path)
    np.testing.assert_array_equal(tr["t_s"], ref.t_s)
    assert np.max(np.abs(tr["depth_m"] - ref.depth_m)) < 1e-6  # signed, attacked, and the same flight

    agent_log = system.log_path("agent").read_text()
    dropped = dict(re.findall(r"(ground\.\w+)=(\d+)", agent_log.split("frames dropped:")[-1]))
    assert dropped == {"ground.unsigned": "2", "ground.mavlink1": "1", "ground.bad_signature": "1",
                       "ground.replay": "1"}
    assert "signing on: key " + sg.key_id(key) in agent_log
    from cagetrack.recording import read_frames

    frames = list(read_frames(system.tlog_path))
    assert len(frames) > 1000 and all(m.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED for _, m in frames)
    assert not any(m.get_type() == "SETUP_SIGNING" for _, m in frames)
    assert list(out.glob("*.rrd")) and system.tlog_path.exists()
    assert key_leaks(out, key, [op.stdout, op.stderr]) == []


@pytest.mark.timeout(120)
def test_signing_timestamp_is_monotonic_across_a_vehicle_restart(tmp_path, systems):
    """A vehicle restarted from its state directory signs again, with timestamps above every one it sent before."""
    key_path = tmp_path / "signing.key"
    sg.write_key_file(key_path, sg.generate_key())
    key = sg.read_key_file(key_path)
    state = tmp_path / "state"
    port = free_port()
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)

    def heartbeats(n: int) -> list[bytes]:
        got: list[bytes] = []
        end = time.monotonic() + 30.0
        while len(got) < n and time.monotonic() < end:
            msg = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None and msg.get_srcSystem() == 1:
                got.append(bytes(msg.get_msgbuf()))
        assert len(got) == n, f"{len(got)} of {n} heartbeats"
        return got

    def ts(f: bytes) -> int:
        return int.from_bytes(f[-12:-6], "little")

    try:
        args = ("--ground", f"udpout:127.0.0.1:{port}", "--state-dir", str(state))
        first = start_system(transport_string("udp"), tmp_path / "a", "sea-trial", gcs=False, sim=False,
                             agent_args=(*args, "--signing-key", str(key_path)))
        systems.append(first)
        before = heartbeats(2)
        assert first.close()["agent"] == 0
        stored = json.loads((state / sg.STATE_FILE).read_text())["timestamp"]
        second = start_system(transport_string("udp"), tmp_path / "b", "sea-trial", gcs=False, sim=False,
                              agent_args=args)  # no key given: the state directory's
        systems.append(second)
        after = heartbeats(2)
    finally:
        m.close()
    verify = sg.SigningState(key)
    assert all(verify.check(f) is None for f in before)
    assert ts(before[0]) < ts(before[1]) <= stored < ts(after[0]) < ts(after[1])
    assert verify.check(after[0]) is None  # the same key, a newer timestamp on the same stream


@pytest.mark.timeout(240)
def test_demo_with_signing_flies_signed_and_keygen_writes_a_0600_key(tmp_path):
    """`cagetrack demo --signing` flies the scenario with every recorded frame signed (key made for the run, kept
    out of its files); `gcs signing keygen` writes a 0600 key file and refuses to overwrite it."""
    cli = [sys.executable, "-m", "cagetrack.app"]
    kg = subprocess.run([*cli, "gcs", "signing", "keygen", str(tmp_path / "k")], capture_output=True, text=True,
                        timeout=60)
    assert kg.returncode == 0, kg.stderr
    assert (tmp_path / "k").stat().st_mode & 0o777 == 0o600 and len(sg.read_key_file(tmp_path / "k")) == 32
    again = subprocess.run([*cli, "gcs", "signing", "keygen", str(tmp_path / "k")], capture_output=True, text=True,
                           timeout=60)
    assert again.returncode == 2 and "exists" in again.stderr
    scenario = short_sea_trial(tmp_path)
    demo = subprocess.run([*cli, "demo", "--signing", "--transport", "udp", "--runs", str(tmp_path / "runs"),
                           "--scenario", str(scenario)], capture_output=True, text=True, timeout=200)
    assert demo.returncode == 0, demo.stdout + demo.stderr
    assert "MAVLink 2 signed" in demo.stdout
    (out,) = (tmp_path / "runs").glob("demo-*")
    key = sg.read_key_file(out / "keys" / "signing.key")
    from cagetrack.recording import read_frames

    frames = list(read_frames(out / "flight.tlog"))
    assert {m.get_srcSystem() for _, m in frames} == {1, 100, 255}
    assert all(m.get_msgbuf()[2] & mavlink.MAVLINK_IFLAG_SIGNED for _, m in frames)
    verify = sg.SigningState(key)
    assert all(verify.check(m.get_msgbuf()) is None for _, m in frames[:200] if m.get_srcSystem() == 1)
    ref = run_scenario(scenario)
    tr = read_trace(out / "trace.csv")
    assert np.max(np.abs(tr["depth_m"] - ref.depth_m)) < 1e-6
    for sub in ("keys", "state"):  # where the key belongs; everywhere else it must not be
        for p in (out / sub).rglob("*"):
            if p.is_file():
                p.rename(tmp_path / f"{sub}-{p.parent.name}-{p.name}")
    assert key_leaks(out, key, [demo.stdout, demo.stderr]) == []


@pytest.mark.timeout(180)
def test_mavproxy_signing_procedure_talks_to_a_signed_vehicle(tmp_path, systems):
    """What MAVProxy's `signing setup PASSPHRASE` does (pymavlink's setup_signing_send, then mavutil's setup_signing
    with sha256 of the passphrase) keys the vehicle; its heartbeats then pass pymavlink's own check and its mode
    command is ACCEPTED. (Its procedure over mavutil alone; test_mavproxy_signing.py runs MAVProxy itself.)"""
    key_path = tmp_path / "k"
    kg = subprocess.run([sys.executable, "-m", "cagetrack.app", "gcs", "signing", "keygen", str(key_path),
                         "--passphrase"], input="sesame\nsesame\n", capture_output=True, text=True, timeout=60)
    assert kg.returncode == 0, kg.stderr
    key = sg.read_key_file(key_path)
    import hashlib

    assert key == hashlib.sha256(b"sesame").digest()  # MAVProxy's passphrase_to_key
    port = free_port()
    system = start_system(transport_string("udp"), tmp_path, "sea-trial", realtime=True, gcs=False,
                          agent_args=("--ground", f"udpout:127.0.0.1:{port}", "--state-dir", str(tmp_path / "st")),
                          sim_args=("--signing-key", str(key_path)))
    systems.append(system)
    m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    try:
        assert m.wait_heartbeat(timeout=30) is not None
        m.mav.setup_signing_send(1, 1, list(key), sg.now_ticks())  # MAVProxy: cmd_signing_setup
        m.setup_signing(key, sign_outgoing=True)  # then cmd_signing_key: pymavlink verifies from now on
        hb = None
        end = time.monotonic() + 20
        while time.monotonic() < end and hb is None:
            msg = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None and msg.get_srcSystem() == 1 and msg._signed:
                hb = msg
        assert hb is not None, "no signed heartbeat passed pymavlink's check"
        # the vehicle flying: its start mode (AUTO) is entered at its first sensor step; a mode change before it is
        # refused for want of data, and in real time the sim bridge first waits to hear the vehicle
        end = time.monotonic() + 30
        while time.monotonic() < end and mavutil.mode_string_v10(hb) != "AUTO":
            msg = m.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if msg is not None and msg.get_srcSystem() == 1 and msg._signed:
                hb = msg
        assert mavutil.mode_string_v10(hb) == "AUTO", "the vehicle never entered its start mode"
        m.mav.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                2, 0, 0, 0, 0, 0)  # DEPTH_HOLD (ArduSub ALT_HOLD)
        ack = None
        end = time.monotonic() + 20
        while time.monotonic() < end and ack is None:
            msg = m.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
            if msg is not None and msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                ack = msg
        assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED and ack._signed
        assert m.mav.signing.badsig_count == 0
    finally:
        m.close()
    assert sg.read_key_file(tmp_path / "st" / sg.KEY_FILE) == key


@pytest.mark.timeout(180)
def test_a_signing_sim_bridge_takes_only_signed_fault_injections(tmp_path, systems):
    """A sim bridge signing with the key ignores an unsigned INJECT_FAILURE (no ACK, the trace shows no fault) and
    ACCEPTS the same command signed with the key named by CAGETRACK_SIGNING_KEY (the trace shows it)."""
    import os

    key_path = tmp_path / "k"
    sg.write_key_file(key_path, sg.generate_key())
    transport = transport_string("udp")
    system = start_system(transport, tmp_path, "sea-trial", realtime=True, gcs=False,
                          agent_args=("--signing-key", str(key_path), "--ground", f"udpout:127.0.0.1:{free_port()}"),
                          sim_args=("--signing-key", str(key_path)))
    systems.append(system)
    cmd = [sys.executable, "-m", "cagetrack.app", "inject-failure", "depth", "stuck", "--link", transport,
           "--timeout", "3"]
    env = {k: v for k, v in os.environ.items() if k != "CAGETRACK_SIGNING_KEY"}
    end = time.monotonic() + 60
    while "1200 steps, real time" not in system.log_path("sim").read_text() and time.monotonic() < end:
        time.sleep(0.1)  # the sim bridge is up and listening on its control link
    unsigned = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env)
    assert unsigned.returncode != 0 and "no COMMAND_ACK" in unsigned.stderr
    signed = subprocess.run(cmd, capture_output=True, text=True, timeout=60,
                            env={**env, "CAGETRACK_SIGNING_KEY": str(key_path)})
    assert signed.returncode == 0 and "ACCEPTED" in signed.stdout, signed.stdout + signed.stderr
    time.sleep(1.0)
    system.close()
    tr = read_trace(system.trace_path)
    faults = [f for f in tr["faults"] if f != "none"]
    assert faults and all("depth" in f for f in faults)  # the signed one acted, and only it
    assert "control link: dropped bad frame: unsigned" in system.log_path("sim").read_text()
