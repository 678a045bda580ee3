"""The browser path: real vehicles fly into the ground station's web viewer, and the page's viewer holds them."""

from __future__ import annotations

import base64
import io
import re
import signal
import subprocess
import sys
import time
from collections import Counter
from urllib.parse import urlparse

import numpy as np

from gcs.recordings.tlog import read_tlog
from gcs.station.launch import free_port, stop_processes
from tests.conftest import REPO, wait_until
from tests.gcs.dashboard.headless_chromium import Chromium
from tests.gcs.dashboard.test_dashboard import blueprint_view_origins, rrd_rows

ARTIFACTS = REPO / "test-artifacts"
SYSIDS = (1, 2)

#: Run before the page's scripts: keep every rerun WebHandle the page makes (it holds its one in a
#: local variable), so the test can ask the viewer what it holds.
KEEP_HANDLES = """
(() => {
  const poll = setInterval(() => {
    let wb;
    try { wb = wasm_bindgen; } catch (e) { return; }  // re_viewer.js not loaded yet
    if (!wb || !wb.WebHandle) return;
    clearInterval(poll);
    wb.WebHandle = new Proxy(wb.WebHandle, {construct(target, args, newTarget) {
      const h = Reflect.construct(target, args, newTarget);
      (window.__rerunHandles = window.__rerunHandles || []).push(h);
      return h;
    }});
  }, 2);
})();
"""

#: The viewer's active recording (or blueprint) as .rrd bytes in base64; null while it has none.
SAVE = """
(() => {
  const hs = window.__rerunHandles || [];
  if (!hs.length) return null;
  let bytes;
  try { bytes = hs[hs.length - 1].%s(); } catch (e) { return null; }
  if (!bytes || !bytes.length) return null;
  let s = '';
  for (let i = 0; i < bytes.length; i += 0x8000) s += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
  return btoa(s);
})()
"""


def start_vehicles(ground_port: int) -> list[subprocess.Popen]:
    """A real agent and sim bridge per vehicle in real time, their telemetry sent to ``ground_port``."""
    procs = []
    for sysid in SYSIDS:
        hil = free_port()
        for args in (("agent", "--link", f"udp:127.0.0.1:{ground_port}", "--realtime", "--sysid", str(sysid),
                      "--hil", f"udpin:127.0.0.1:{hil}", "--ground", f"udpout:127.0.0.1:{ground_port}",
                      "--scenario", "sea-trial", "--peer-timeout", "60"),
                     ("sim-bridge", "sea-trial", "--link", f"udp:127.0.0.1:{ground_port}", "--realtime",
                      "--sysid", str(sysid), "--hil", f"udpout:127.0.0.1:{hil}",
                      "--cage", f"udpout:127.0.0.1:{free_port()}", "--peer-timeout", "60")):
            procs.append(subprocess.Popen([sys.executable, "-m", "cagetrack.app", *args], cwd=REPO,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    return procs


def viewer_store(browser: Chromium, what: str, path) -> bool:
    """Save what the page's viewer holds (``save_recording`` or ``save_blueprint``) to ``path``; False if nothing."""
    b64 = browser.evaluate(SAVE % what, timeout_s=60.0)
    if not b64:
        return False
    path.write_bytes(base64.b64decode(b64))
    return True


def viewer_rows(browser: Chromium, path) -> Counter:
    """Rows per entity of the page viewer's active recording (empty while it has none)."""
    return rrd_rows(path) if viewer_store(browser, "save_recording", path) else Counter()


def pixels(png: bytes) -> np.ndarray:
    """RGB pixels of a PNG, shape (height, width, 3), int."""
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=int)


def test_web_viewer_shows_two_flying_vehicles(tmp_path, chromium):
    """Two real vehicles fly into `gcs dashboard --view serve`: the page's viewer holds vehicles/1 and vehicles/2,
    laid out, and its plots differ from the blank viewer's."""
    udp, grpc, web = free_port(), free_port(), free_port()
    gcs = subprocess.Popen([sys.executable, "-m", "cagetrack.app",
                            "gcs", "dashboard", "--listen", f"udpin:127.0.0.1:{udp}",
                            "--view", "serve", "--grpc-port", str(grpc), "--web-port", str(web),
                            "--out-dir", str(tmp_path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True, cwd=REPO)
    browser = None
    vehicles: list[subprocess.Popen] = []
    seen = tmp_path / "viewer.rrd"
    try:
        url = ""
        deadline = time.monotonic() + 60
        lines = []
        while not url and time.monotonic() < deadline:
            line = gcs.stderr.readline()
            lines.append(line)
            joined = "".join(lines).replace("\n", "")
            m = re.search(r"(http://127\.0\.0\.1:\d+/\?url=\S+proxy)", joined)
            if m:
                url = m.group(1)
        assert url, "".join(lines)
        assert urlparse(url).hostname == "127.0.0.1"
        browser = Chromium(tmp_path / "chromium-profile")
        browser.open(url, init_scripts=(KEEP_HANDLES,))
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not browser.evaluate("(window.__rerunHandles || []).length"):
            time.sleep(0.5)
        assert any("Wasm loaded" in t for t in browser.console_text()), browser.console_text()[:10]
        assert browser.evaluate("(window.__rerunHandles || []).length") == 1
        # the blank viewer, connected to the station before any vehicle: no vehicle entity, its picture kept
        # (a condition: the station's layout reached the page, so "no vehicle" is not an unconnected viewer's)
        wait_until(lambda: viewer_store(browser, "save_blueprint", tmp_path / "bp0.rrd"), 120.0,
                   "the station's blueprint in the page's viewer", poll_s=0.5)
        assert not [e for e in viewer_rows(browser, seen) if e.startswith("/vehicles/")]
        blank = pixels(browser.screenshot(tmp_path / "blank.png"))

        vehicles = start_vehicles(udp)
        # a condition, not a sleep: the viewer in the page holds a few seconds of both vehicles
        deadline = time.monotonic() + 240
        rows: Counter = Counter()
        while time.monotonic() < deadline:
            try:
                rows = viewer_rows(browser, seen)
            except TimeoutError:  # a loaded machine's page answers a save late: ask again within the deadline
                continue
            if all(rows[f"/vehicles/{s}/depth/vehicle"] >= 40 for s in SYSIDS):
                break
            time.sleep(1.0)
        for s in SYSIDS:
            assert rows[f"/vehicles/{s}/depth/vehicle"] >= 40, rows
            assert rows[f"/vehicles/{s}/planes/angle"] > 0 and rows[f"/vehicles/{s}/attitude/pitch"] > 0, rows
        assert viewer_store(browser, "save_blueprint", tmp_path / "bp.rrd")
        assert {f"vehicles/{s}/depth" for s in SYSIDS} <= max(blueprint_view_origins(tmp_path / "bp.rrd"), key=len)
        # and it is drawn: below the viewer's top bar, the picture is no longer the blank viewer's
        ARTIFACTS.mkdir(exist_ok=True)
        flown = pixels(browser.screenshot(ARTIFACTS / "dashboard-two-vehicles.png"))
        assert flown.shape == blank.shape
        changed = np.any(np.abs(flown - blank)[60:] > 24, axis=-1)
        assert changed.mean() > 0.02, changed.mean()
        # Offline by design: the viewer's calls to outside hosts (fonts, its telemetry, release checks)
        # cannot resolve. Those and their "Failed to fetch" echoes are expected; nothing else is.
        errors = browser.errors()
        external = [e for e in errors if "ERR_NAME_NOT_RESOLVED" in e or "ERR_INTERNET_DISCONNECTED" in e]
        echoes = [e for e in errors if "Failed to fetch" in e]
        other = [e for e in errors if e not in external and e not in echoes]
        assert not other, other
        assert len(echoes) <= len(external), errors
    finally:
        stop_processes(vehicles, grace_s=10.0)
        if browser is not None:
            browser.close()
        gcs.send_signal(signal.SIGTERM)
        out, err = gcs.communicate(timeout=60)
    assert gcs.returncode == 0, err
    rrds = list(tmp_path.glob("gcs-*.rrd"))
    tlogs = list(tmp_path.glob("gcs-*.tlog"))
    assert len(rrds) == 1 and len(tlogs) == 1
    # what the page held is what the station recorded, up to the moment it was asked
    recorded = rrd_rows(rrds[0])
    for s in SYSIDS:
        assert recorded[f"/vehicles/{s}/depth/vehicle"] >= rows[f"/vehicles/{s}/depth/vehicle"]
    srcs = Counter(m.get_srcSystem() for _t, m in read_tlog(tlogs[0]))
    assert srcs[1] > 0 and srcs[2] > 0
