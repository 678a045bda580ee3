"""The browser path: the ground station serves rerun's web viewer and headless Chromium shows the fleet."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from urllib.parse import urlparse

from cagetrack.app.simulate import run_scenario
from gcs.station.launch import free_port
from tests.conftest import REPO, wait_until
from tests.gcs.headless_chromium import Chromium
from tests.gcs.test_dashboard import blueprint_view_origins, rrd_rows
from tests.gcs.trace_frames import trace_frames

ARTIFACTS = REPO / "test-artifacts"


def send_frames(port: int, sysids: tuple[int, ...], steps: int, speedup: float = 10.0) -> int:
    """Send ``steps`` 8 Hz steps of the sea-trial run per vehicle over UDP, ``speedup`` times real time.

    Returns the number of frames sent.
    """
    trace = run_scenario("sea-trial")
    streams = [list(trace_frames(trace, s)) for s in sysids]
    n = 0
    t0 = time.monotonic()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for stream in streams:
            stream.reverse()
        for k in range(steps):
            for stream in streams:
                # one step: every frame up to and including the cage sensor's (the step's last)
                while stream:
                    raw, msg = stream.pop()
                    sock.sendto(raw, ("127.0.0.1", port))
                    n += 1
                    if msg.get_srcSystem() == 100:
                        break
            time.sleep(max(0.0, t0 + (k + 1) * 0.125 / speedup - time.monotonic()))
    return n


def test_web_viewer_shows_two_vehicles_without_errors(tmp_path, chromium):
    """`cagetrack gcs dashboard --view serve` serves the viewer; Chromium loads it without errors; screenshot kept."""
    udp, grpc, web = free_port(), free_port(), free_port()
    gcs = subprocess.Popen([sys.executable, "-m", "cagetrack.app",
                            "gcs", "dashboard", "--listen", f"udpin:127.0.0.1:{udp}",
                            "--view", "serve", "--grpc-port", str(grpc), "--web-port", str(web),
                            "--out-dir", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, cwd=REPO)
    browser = None
    try:
        lines: list[str] = []

        def served_url() -> str | None:
            line = gcs.stderr.readline()  # blocks until the next line (or EOF, if the gcs died)
            if not line and gcs.poll() is not None:
                raise AssertionError("the dashboard exited before serving:\n" + "".join(lines))
            lines.append(line)
            m = re.search(r"(http://127\.0\.0\.1:\d+/\?url=\S+proxy)", "".join(lines).replace("\n", ""))
            return m.group(1) if m else None

        url = wait_until(served_url, 120.0, "the viewer's URL on the dashboard's stderr", poll_s=0.0)
        assert urlparse(url).hostname == "127.0.0.1"
        sent = send_frames(udp, (1, 2), steps=400)
        browser = Chromium(tmp_path / "chromium-profile")
        browser.open(url)
        wait_until(lambda: any("Wasm loaded" in t for t in browser.console_text()), 180.0,
                   "'Wasm loaded' on the viewer's console", poll_s=0.5)
        ARTIFACTS.mkdir(exist_ok=True)
        shot = ARTIFACTS / "dashboard-two-vehicles.png"
        # the viewer fetches the recording from the gRPC server and draws it: wait until it has drawn
        # (a blank or half-built page is a small PNG), not for a fixed time
        wait_until(lambda: len(browser.screenshot(shot)) > 20_000, 180.0, "a drawn dashboard (PNG > 20 kB)",
                   poll_s=1.0)
        png = browser.screenshot(shot)
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000  # a drawn dashboard, not a blank page
        assert browser.evaluate("document.querySelectorAll('canvas').length") >= 1
        # Offline by design: the viewer's calls to outside hosts (fonts, its telemetry, release checks)
        # cannot resolve. Those and their "Failed to fetch" echoes are expected; nothing else is.
        errors = browser.errors()
        external = [e for e in errors if "ERR_NAME_NOT_RESOLVED" in e or "ERR_INTERNET_DISCONNECTED" in e]
        echoes = [e for e in errors if "Failed to fetch" in e]
        other = [e for e in errors if e not in external and e not in echoes]
        assert not other, other
        assert len(echoes) <= len(external), errors
    finally:
        if browser is not None:
            browser.close()
        gcs.send_signal(signal.SIGTERM)
        out, err = gcs.communicate(timeout=60)
    assert gcs.returncode == 0, err
    rrds = list(tmp_path.glob("*.rrd"))
    tlogs = list(tmp_path.glob("*.tlog"))
    assert len(rrds) == 1 and len(tlogs) == 1
    rows = rrd_rows(rrds[0])
    for s in (1, 2):
        assert rows[f"/vehicles/{s}/depth/vehicle"] == 400
    assert {"vehicles/1/depth", "vehicles/2/depth"} <= max(blueprint_view_origins(rrds[0]), key=len)
    from gcs.recordings.tlog import read_tlog

    srcs = Counter(m.get_srcSystem() for _t, m in read_tlog(tlogs[0]))
    assert srcs[1] > 0 and srcs[2] > 0 and sum(srcs.values()) == sent
    assert os.path.getsize(ARTIFACTS / "dashboard-two-vehicles.png") > 0
