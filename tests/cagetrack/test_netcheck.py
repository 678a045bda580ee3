"""The isolation check behind the split-networks mission: it must be able to fail."""

from __future__ import annotations

import socket
import subprocess
import sys

CHECK = [sys.executable, "-m", "cagetrack.netcheck"]


def test_reach_and_unknown_hold():
    """A listening loopback port is reached and a name under .invalid does not resolve: exit 0."""
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        port = srv.getsockname()[1]
        r = subprocess.run([*CHECK, "--reach", f"127.0.0.1:{port}", "--unknown", "agent.invalid"],
                           capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "unknown agent.invalid: ok" in r.stdout


def test_a_name_that_resolves_fails_the_check():
    """A host that resolves (localhost) given as --unknown makes the check exit 1 and say why."""
    r = subprocess.run([*CHECK, "--unknown", "localhost"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 1
    assert "FAILED: resolves to" in r.stdout


def test_a_closed_port_fails_the_check():
    """A loopback port nobody listens on given as --reach makes the check exit 1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r = subprocess.run([*CHECK, "--reach", f"127.0.0.1:{port}", "--retry", "0.5"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 1
    assert "FAILED" in r.stdout


def test_nothing_to_check_is_refused():
    """No check given is bad input (argparse exit 2), not a pass."""
    r = subprocess.run(CHECK, capture_output=True, text=True, timeout=30)
    assert r.returncode == 2


def test_connected_sees_an_established_connection_and_only_then():
    """--connected PORT passes while a TCP connection to that port is open, fails once it is closed."""
    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        srv.listen()
        port = srv.getsockname()[1]
        cli = socket.create_connection(("127.0.0.1", port), 2)
        peer, _ = srv.accept()
        r = subprocess.run([*CHECK, "--connected", str(port)], capture_output=True, text=True, timeout=30)
        assert r.returncode == 0, r.stdout
        cli.close()
        peer.close()
    r = subprocess.run([*CHECK, "--connected", str(port)], capture_output=True, text=True, timeout=30)
    assert r.returncode == 1
    assert "no established connection" in r.stdout
