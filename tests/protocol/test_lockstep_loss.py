"""Lockstep through a lossy link: a loopback UDP proxy that drops and duplicates datagrams changes nothing."""

from __future__ import annotations

import random
import re
import select
import socket
import threading

import numpy as np
import pytest

from cagetrack.app.simulate import run_scenario
from cagetrack.link import UDP_OFFSETS
from cagetrack.scenario import find_scenario
from gcs.station.demo import read_trace
from gcs.station.launch import start_system, transport_string


class LossyProxy:
    """Relay datagrams between a client (who speaks first) and a fixed server port, dropping and duplicating.

    Parameters
    ----------
    server_port : int
        Loopback port of the side that binds (``udpin``); the client sends to :attr:`port` instead.
    seed : int
        Seed of the drop/duplicate decisions (one generator per proxy).
    drop, dup : float
        Probability that a datagram is dropped, or (if not dropped) sent twice.
    """

    def __init__(self, server_port: int, seed: int, drop: float, dup: float) -> None:
        self.server = ("127.0.0.1", server_port)
        self.rng = random.Random(seed)
        self.drop, self.dup = drop, dup
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.port = self.front.getsockname()[1]
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.client: tuple[str, int] | None = None
        self.relayed = self.dropped = self.duplicated = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lossy-proxy", daemon=True)
        self._thread.start()

    def _forward(self, sock: socket.socket, data: bytes, to: tuple[str, int]) -> None:
        r = self.rng.random()
        if r < self.drop:
            self.dropped += 1
            return
        copies = 2 if r < self.drop + self.dup else 1
        self.duplicated += copies - 1
        for _ in range(copies):
            try:
                sock.sendto(data, to)
            except OSError:
                pass  # the server not bound yet: as lost as a drop, and the sender resends
        self.relayed += 1

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.front, self.back], [], [], 0.1)
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                if sock is self.front:
                    self.client = addr
                    self._forward(self.back, data, self.server)
                elif self.client is not None:
                    self._forward(self.front, data, self.client)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.front.close()
        self.back.close()


@pytest.fixture
def short_sea_trial(tmp_path):
    """The sea-trial scenario cut to 60 s (480 steps, the handoff at 40 s included), as a file."""
    text = find_scenario("sea-trial").read_text()
    path = tmp_path / "sea-trial-60s.toml"
    path.write_text(re.sub(r"(?m)^duration_s = .*$", "duration_s = 60.0", text))
    return path


TRUTH = ("t_s", "depth_m", "cage_m", "planes_rad", "error_m", "pitch_rad", "pitch_rate_rad_s", "heave_m_s",
         "depth_rate_m_s")


@pytest.mark.timeout(900)
def test_lockstep_through_drops_and_duplicates_equals_the_loss_free_run(tmp_path, systems, short_sea_trial):
    """Datagrams dropped and duplicated on the HIL and ground links: the sim truth is the loss-free one, via resends."""
    clean = start_system(transport_string("udp"), tmp_path / "clean", str(short_sea_trial))
    systems.append(clean)
    assert clean.wait_sim(800.0) == 0
    clean.close()
    transport = transport_string("udp")
    base = int(transport.rsplit(":", 1)[1])
    hil = LossyProxy(base + UDP_OFFSETS["hil"], seed=15, drop=0.03, dup=0.03)
    ground = LossyProxy(base + UDP_OFFSETS["ground"], seed=16, drop=0.03, dup=0.03)
    try:
        lossy = start_system(transport, tmp_path / "lossy", str(short_sea_trial),
                             sim_args=("--hil", f"udpout:127.0.0.1:{hil.port}"),
                             agent_args=("--ground", f"udpout:127.0.0.1:{ground.port}"))
        systems.append(lossy)
        assert lossy.wait_sim(800.0) == 0
        lossy.close()
    finally:
        hil.close()
        ground.close()
    # the proxies did their damage on both links
    assert min(hil.dropped, hil.duplicated, ground.dropped, ground.duplicated) > 10
    want, got = read_trace(clean.trace_path), read_trace(lossy.trace_path)
    assert got["t_s"].size == want["t_s"].size == 480
    for col in TRUTH:  # step for step, the same truth (the same float32 frames went over both runs)
        assert np.max(np.abs(got[col] - want[col])) < 1e-9, col
    # and both are the in-process run (up to MAVLink's float32 sensor fields, as tests/protocol/test_lockstep.py)
    ref = run_scenario(str(short_sea_trial))
    np.testing.assert_array_equal(got["t_s"], ref.t_s)
    assert np.max(np.abs(got["depth_m"] - ref.depth_m)) < 1e-6
    # the losses were repaired by the sim bridge resending the step (its closing log line)
    counts = {}
    for name, system in (("clean", clean), ("lossy", lossy)):
        text = system.log_path("sim").read_text()
        m = re.search(r"scenario complete: (\d+) steps, (\d+) resends", text)
        assert m, text[-2000:]
        counts[name] = (int(m.group(1)), int(m.group(2)))
    assert counts["lossy"][0] == counts["clean"][0] == 480
    assert counts["lossy"][1] >= 10 + counts["clean"][1]
