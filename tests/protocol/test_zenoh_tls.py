"""Zenoh with TLS, mutual authentication and access control (docs/zenoh-router-tls.json5), over real
processes on loopback: a router with the deployment's certificates, every process a client of it.

Attacks, each by a client on the test's side: a certificate from another CA, no certificate, a
router with another CA's certificate (the vehicle must refuse it), and a client with a *valid*
certificate of the wrong role (the sim bridge's) sending mode commands on the ground station's
key and listening on the vehicle's telemetry. Verdicts come from the sim bridge's truth (trace),
the attacker's own counts, and the router's log.
"""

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
import zenoh
from pymavlink.dialects.v20 import common as mavlink

from cagetrack.app.simulate import run_scenario
from cagetrack.certs import CERTS_ENV, make_deployment, zenoh_tls_settings
from cagetrack.link import key
from cagetrack.messages import GCS_COMPID, GCS_SYSID, new_mav
from cagetrack.modes import Mode
from cagetrack.scenario import SCENARIO_DIR
from gcs.station.demo import read_trace
from gcs.station.launch import free_port, start_system, stop_processes
from tests.protocol.conftest import accepts_tcp

ROOT = Path(__file__).resolve().parents[2]
ROLES = ["router", "vehicle", "gcs", "sim", "injector"]




class Router:
    """``cagetrack router`` with the TLS + ACL config on a free loopback port; its log in ``log``."""

    def __init__(self, certs: Path, log: Path) -> None:
        self.port = free_port()
        self.endpoint = f"tls/127.0.0.1:{self.port}"
        self.log = log
        fh = open(log, "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "cagetrack.app", "router", "--config", str(ROOT / "docs" / "zenoh-router-tls.json5"),
             "--listen", self.endpoint], stdout=fh, stderr=fh, stdin=subprocess.DEVNULL, text=True,
            env={**__import__("os").environ, CERTS_ENV: str(certs), "PYTHONUNBUFFERED": "1"})
        fh.close()
        end = time.monotonic() + 60
        while not accepts_tcp(self.port):
            assert self.proc.poll() is None and time.monotonic() < end, log.read_text()
            time.sleep(0.1)

    def text(self, settle_s: float = 0.5) -> str:
        time.sleep(settle_s)  # the router's log thread writes a moment after the event
        return self.log.read_text()


@pytest.fixture
def certs(tmp_path_factory) -> Path:
    """This deployment's certificates."""
    d = tmp_path_factory.mktemp("pki") / "deploy"
    make_deployment(d, ROLES)
    return d


@pytest.fixture
def router(certs, tmp_path):
    r = Router(certs, tmp_path / "router.log")
    yield r
    stop_processes([r.proc])


def client(endpoint: str, tls: dict) -> zenoh.Session:
    """A zenoh client session of the router with these TLS settings (no retry)."""
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", json.dumps([endpoint]))
    c.insert_json5("scouting/multicast/enabled", "false")
    for k, v in tls.items():
        c.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    return zenoh.open(c)


def short_scenario(tmp_path: Path, seconds: float = 60.0) -> Path:
    """sea-trial cut to ``seconds`` (the handoff at 40 s included)."""
    path = tmp_path / "sea-trial-short.toml"
    path.write_text(re.sub(r"duration_s = [0-9.]+", f"duration_s = {seconds}",
                           (SCENARIO_DIR / "sea-trial.toml").read_text(), count=1))
    return path


def test_wrong_certificates_are_refused_at_connection(router, certs, tmp_path, monkeypatch):
    """Another CA's client certificate, no client certificate, and a router with another CA's
    certificate are each refused in the TLS handshake; the router logs both of its refusals."""
    other = tmp_path / "other"
    make_deployment(other, ["gcs", "router"])  # a stranger's deployment: same role names, own CA
    ca = str(certs / "ca" / "ca.pem")  # the CA certificate is no secret: assume the stranger has it
    stranger = {"root_ca_certificate": ca, "enable_mtls": True,
                "connect_private_key": str(other / "gcs" / "key.pem"),
                "connect_certificate": str(other / "gcs" / "cert.pem")}
    with pytest.raises(zenoh.ZError):
        client(router.endpoint, stranger)
    with pytest.raises(zenoh.ZError):
        client(router.endpoint, {"root_ca_certificate": ca})
    # a real process with the stranger's certificates: exits with the reason, never connected
    monkeypatch.setenv(CERTS_ENV, str(other))
    res = subprocess.run([sys.executable, "-m", "cagetrack.app", "gcs", "run", "--link",
                          f"zenoh:{router.endpoint}?listen=0"], capture_output=True, text=True, timeout=60,
                         stdin=subprocess.DEVNULL)
    assert res.returncode != 0 and "cannot open zenoh session" in res.stdout + res.stderr, res.stderr
    log = router.text()
    assert "TLS connection refused: invalid peer certificate" in log, log
    assert "TLS connection refused: peer sent no certificates" in log, log
    assert "Accepted TLS connection" not in log, log
    # the other way round: the real vehicle refuses a router whose certificate another CA signed
    port = free_port()
    fake = zenoh.Config()
    fake.insert_json5("mode", '"router"')
    fake.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    fake.insert_json5("scouting/multicast/enabled", "false")
    for k, v in zenoh_tls_settings(other / "router").items():
        fake.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    with zenoh.open(fake):
        with pytest.raises(zenoh.ZError):
            client(f"tls/127.0.0.1:{port}", zenoh_tls_settings(certs / "vehicle"))


class Attacker:
    """A client with a valid certificate of ``role``: sends DO_SET_MODE SURFACE as the ground
    station (its system and component ids) on gcs2veh at 20 Hz, and counts what it hears on the
    vehicle's telemetry (veh2gcs) and on the vehicle's HIL replies (veh2sim)."""

    def __init__(self, endpoint: str, role_dir: Path) -> None:
        self.session = client(endpoint, zenoh_tls_settings(role_dir))
        self.heard = {"veh2gcs": 0, "veh2sim": 0}
        self.sent = 0
        for d in self.heard:
            self.session.declare_subscriber(key(1, d), lambda s, d=d: self._count(d))
        self.pub = self.session.declare_publisher(key(1, "gcs2veh"))
        mav = new_mav(GCS_SYSID, GCS_COMPID)
        self.frame = bytes(mavlink.MAVLink_command_long_message(
            1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(Mode.SURFACE),
            0, 0, 0, 0, 0).pack(mav))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _count(self, d: str) -> None:
        self.heard[d] += 1

    def _run(self) -> None:
        while not self._stop.wait(0.05):
            self.pub.put(self.frame)
            self.session.put(key(1, "gcs2veh"), self.frame)  # and without a declared publisher
            self.sent += 2

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.session.close()


def fly_attacked(endpoint: str, certs: Path, attacker_role: str, tmp_path: Path, scenario: Path):
    """The short mission through the router while an attacker with ``attacker_role``'s certificate
    runs; returns (sim-bridge trace, attacker)."""
    attacker = Attacker(endpoint, certs / attacker_role)
    try:
        system = start_system(f"zenoh:{endpoint}?listen=0", tmp_path, str(scenario))
        try:
            assert system.wait_sim(240.0) == 0, system.log_path("sim").read_text()[-3000:]
        finally:
            system.close()
    finally:
        attacker.close()
    return read_trace(system.trace_path), attacker


@pytest.mark.timeout(600)
def test_sea_trial_flies_over_tls_and_acl_through_the_router(router, certs, tmp_path, monkeypatch):
    """All three as TLS clients of the ACL router (each with its own role's certificate): the
    lockstep trace equals the in-process run, and the router denies none of their traffic."""
    monkeypatch.setenv(CERTS_ENV, str(certs))
    scenario = short_scenario(tmp_path)
    system = start_system(f"zenoh:{router.endpoint}?listen=0", tmp_path, str(scenario))
    try:
        assert system.wait_sim(240.0) == 0, system.log_path("sim").read_text()[-3000:]
    finally:
        codes = system.close()
    assert codes == {"gcs": 0, "agent": 0, "sim": 0}
    tr = read_trace(system.trace_path)
    assert np.max(np.abs(tr["depth_m"] - run_scenario(str(scenario)).depth_m)) < 1e-6
    assert any(e["event"] == "statustext" and "handoff" in e["text"] for e in system.events())
    log = router.text()
    for role in ("vehicle", "gcs", "sim"):
        assert f"Common Name: {role}." in log, log
    assert "ACL denied" not in log, log


@pytest.mark.timeout(900)
def test_acl_denied_publisher_and_listener_get_nothing_through(router, certs, tmp_path, monkeypatch):
    """A client with the sim bridge's valid certificate sends SURFACE commands as the ground station
    all mission long and listens on the vehicle's telemetry: none of it gets through (truth equals
    the in-process run; it hears no telemetry though it hears the HIL replies its role may), and the
    router logs the denials. The same attack with the ground station's certificate does surface the
    vehicle: the attack is real, the ACL is what stops it."""
    monkeypatch.setenv(CERTS_ENV, str(certs))
    scenario = short_scenario(tmp_path)
    truth = run_scenario(str(scenario)).depth_m
    tr, attacker = fly_attacked(router.endpoint, certs, "sim", tmp_path / "denied", scenario)
    assert attacker.sent > 20
    assert np.max(np.abs(tr["depth_m"] - truth)) < 1e-6
    assert attacker.heard["veh2sim"] > 100 and attacker.heard["veh2gcs"] == 0, attacker.heard
    log = router.text()
    assert re.search(r"ACL denied: sim \(\w+\) Declare Subscriber \(egress\) on cagetrack/1/mavlink/gcs2veh", log), log
    assert re.search(r"ACL denied: sim \(\w+\) Declare Subscriber \(ingress\) on cagetrack/1/mavlink/veh2gcs", log), log
    # the control: a stolen ground-station key is not something the ACL can tell apart
    tr, attacker = fly_attacked(router.endpoint, certs, "gcs", tmp_path / "allowed", scenario)
    assert attacker.heard["veh2gcs"] > 0
    assert np.max(np.abs(tr["depth_m"] - truth)) > 1.0


def test_tls_endpoint_without_certificates_is_refused_with_the_reason(monkeypatch):
    """A tls/ link with no CAGETRACK_ZENOH_CERTS is refused before any connection, naming the
    variable; with it, each node's links present its own role's certificate."""
    from cagetrack.errors import CagetrackError
    from cagetrack.link import ZenohSession, plan_links

    monkeypatch.delenv(CERTS_ENV, raising=False)
    with pytest.raises(CagetrackError, match=CERTS_ENV):
        ZenohSession(("tls/127.0.0.1:9",), False, "vehicle")
    roles = {node: {s.role for s in plan_links(node, "zenoh:tls/127.0.0.1:7447?listen=0").values()}
             for node in ("agent", "sim", "sim-control", "gcs", "injector")}
    assert roles == {"agent": {"vehicle"}, "sim": {"sim"}, "sim-control": {"sim"}, "gcs": {"gcs"},
                     "injector": {"injector"}}
