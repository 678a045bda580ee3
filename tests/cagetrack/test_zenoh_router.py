"""The Zenoh router of our own image really routes: real processes, loopback only."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import pytest

from cagetrack.errors import CagetrackError
from cagetrack.zenoh_router import client_config, router_config

PROBE = [sys.executable, "-m", "cagetrack.zenoh_router"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_listening(port: int, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), 0.5).close()
            return
        except OSError:
            time.sleep(0.1)
    raise AssertionError(f"nothing listening on 127.0.0.1:{port}")


@pytest.fixture
def router():
    """A router process on a free loopback port; yields (endpoint, process)."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = subprocess.Popen([*PROBE, "router", "--listen", endpoint], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        wait_listening(port)
        yield endpoint, proc
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def echo_through(endpoint: str, message: str) -> tuple[subprocess.CompletedProcess, subprocess.CompletedProcess]:
    # generous timeouts: guards against a hang on a loaded machine, each exchange ends as soon as it is done
    server = subprocess.Popen([*PROBE, "serve", "--connect", endpoint, "--timeout", "180"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ask = subprocess.run([*PROBE, "ask", "--connect", endpoint, "--message", message, "--timeout", "150"],
                             capture_output=True, text=True, timeout=300)
        out, err = server.communicate(timeout=300)
    finally:
        if server.poll() is None:
            server.kill()
            server.wait()
    return ask, subprocess.CompletedProcess(server.args, server.returncode, out, err)


def test_two_clients_exchange_through_router(router):
    """Two client-mode sessions, each connected only to the router, exchange a message through it."""
    endpoint, proc = router
    ask, serve = echo_through(endpoint, "hello cage")
    assert ask.returncode == 0, ask.stderr
    assert serve.returncode == 0, serve.stderr
    answer = json.loads(ask.stdout.strip().splitlines()[-1])
    assert answer["echo"] == "hello cage"
    server_zid = serve.stdout.split()[2]  # "echo server <zid> ready ..."
    assert answer["server"] == server_zid
    # The router the asker was connected to is the one this test started.
    proc.terminate()
    out, _ = proc.communicate(timeout=10)
    assert answer["router"] == out.split()[2]  # "zenoh router <zid> listening ..."


def test_no_router_no_exchange():
    """Without a router, a client gives up on its own --timeout (exit 2), saying no router answered within it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # timeout=: a guard against a hang only; that the client gave up on its own 2 s is read from its message
    ask = subprocess.run([*PROBE, "ask", "--connect", endpoint, "--timeout", "2"],
                         capture_output=True, text=True, timeout=300)
    assert ask.returncode == 2
    assert f"no zenoh router at {endpoint} within 2 s" in ask.stderr, ask.stderr


def _closed_by_peer(s: socket.socket) -> bool:
    """Read ``s`` until the peer closes it (EOF or reset); False if the guard of the socket's timeout ran out."""
    try:
        while s.recv(4096):
            pass
    except ConnectionResetError:
        pass
    except TimeoutError:
        return False
    return True


def test_router_survives_garbage(router):
    """Junk bytes and a dropped connection on the router's port do not stop it routing."""
    endpoint, proc = router
    port = int(endpoint.rsplit(":", 1)[1])
    junk_conns = []
    for junk in (b"\x00" * 64, b"GET / HTTP/1.1\r\n\r\n", bytes(range(256))):
        s = socket.create_connection(("127.0.0.1", port), 2)
        s.sendall(junk)
        s.settimeout(120.0)  # a guard against a hang; the router ends a junk session within its open timeout
        junk_conns.append(s)
    try:
        # the router has handled each junk connection (it hung up on it), so it survived it, not just not yet
        assert all([_closed_by_peer(s) for s in junk_conns]), "the router kept a junk connection open"
    finally:
        for s in junk_conns:
            s.close()  # and a dropped connection (ours, closed from this end too)
    assert proc.poll() is None
    ask, serve = echo_through(endpoint, "still routing")
    assert ask.returncode == 0 and serve.returncode == 0, ask.stderr + serve.stderr
    assert json.loads(ask.stdout.strip().splitlines()[-1])["echo"] == "still routing"


def test_router_port_taken_fails_clearly(router):
    """A second router on a taken port exits 2 saying it cannot listen, and the first keeps running."""
    endpoint, proc = router
    res = subprocess.run([*PROBE, "router", "--listen", endpoint], capture_output=True, text=True, timeout=30)
    assert res.returncode == 2 and "cannot listen" in res.stderr
    assert proc.poll() is None


def test_configs_need_endpoints():
    """A router with nothing to listen on, or a client with no router, is refused."""
    with pytest.raises(CagetrackError):
        router_config([])
    with pytest.raises(CagetrackError):
        client_config([])
    with pytest.raises(CagetrackError):
        client_config(["not-an-endpoint"])


def test_router_security_log_keeps_denials_and_refusals_only():
    """Of zenoh's ACL trace, allowed decisions are dropped, computed permissions are DEBUG, dropped
    messages and withheld subscribers are WARNING (with the client's CN), TLS refusals WARNING."""
    import logging

    from cagetrack.zenoh_router import _security_line

    pre = "\x1b[2m2026-12-16T20:54:50.5Z\x1b[0m \x1b[35mTRACE\x1b[0m  rx-0 ThreadId(08) " \
          "\x1b[2mzenoh::net::routing::interceptor::access_control\x1b[0m\x1b[2m:\x1b[0m "
    names: dict[str, str] = {}
    computed = (pre + "69a4 on Interface(lo)+CertCommonName(sim)+Transport(Tls)+69a4 is unauthorized to "
                "Put (ingress) on cagetrack/1/mavlink/gcs2veh")
    assert _security_line(computed, names)[0] == logging.DEBUG
    assert names == {"69a4": "sim"}
    assert _security_line(pre + "Using cached result: 69a4 is authorized to Put (ingress) on k", names) is None
    level, _, text = _security_line(pre + "Using cached result: 69a4 is unauthorized to Declare Subscriber "
                                    "(ingress) on cagetrack/1/mavlink/veh2gcs", names)
    assert level == logging.WARNING and text.startswith("ACL denied: sim (69a4) Declare Subscriber")
    withheld = (pre + "69a4 on Interface(lo)+CertCommonName(sim)+Transport(Tls)+69a4 is unauthorized to "
                "Declare Subscriber (egress) on cagetrack/1/mavlink/gcs2veh")
    assert _security_line(withheld, names)[0] == logging.WARNING
    tls = ("2026-12-16T20:55:58Z  WARN acc-0 ThreadId(06) zenoh_link_tls::unicast: invalid peer certificate: "
           "BadSignature. Hint: increase the system open file limit.")
    assert _security_line(tls, names) == (logging.WARNING, "tls invalid peer certificate: BadSignature",
                                          "TLS connection refused: invalid peer certificate: BadSignature")
    eof = "2026-12-16T20:55:58Z  WARN acc-0 ThreadId(06) zenoh_link_tls::unicast: tls handshake eof"
    assert _security_line(eof, names)[0] == logging.DEBUG
