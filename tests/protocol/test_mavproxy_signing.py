"""MAVProxy as the ground station of a signed vehicle: its own `signing` module keys the vehicle and talks to it.

MAVProxy is not a dependency: on x86-64 Linux its wheel requires vtk, opencv-python and matplotlib (a 3D map's
stacks, 1.3 GB with them), none of which a headless `mavproxy.py` imports. The test installs it once, without
those (``pip install --no-deps`` of MAVProxy, our pinned pymavlink and the few modules the console needs), into a
venv of its own cached under ``$XDG_CACHE_HOME/cagetrack/`` (``~/.cache``; 250 MB), or uses the ``mavproxy.py``
named by ``CAGETRACK_MAVPROXY``. It is skipped, saying why, only when that install is impossible (no index).
"""

from __future__ import annotations

import fcntl
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from cagetrack import signing as sg
from cagetrack.scenario import find_scenario
from gcs.station.demo import read_trace
from gcs.station.launch import free_port, start_system, transport_string

#: MAVProxy's own pins: the release, our pymavlink, and what its console imports (MAVProxy's METADATA, 1.8.75).
MAVPROXY_PINS = ("MAVProxy==1.8.75", "pymavlink==2.4.50", "pyserial==3.5", "lxml==6.2.1", "fastcrc==0.5.0")
PASSPHRASE = "cagetrack-sesame"
HOLD_M, MISSION_M = 1.5, 5.0  # what DEPTH_HOLD holds, and where the mission would have gone instead


def mavproxy_exe() -> Path:
    """``mavproxy.py`` in its cached venv (made on first use, under a lock: test runs may race for it)."""
    given = os.environ.get("CAGETRACK_MAVPROXY")
    if given:
        return Path(given)
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "cagetrack"
    venv = cache / ("mavproxy-" + MAVPROXY_PINS[0].split("==")[1])
    exe = venv / "bin" / "mavproxy.py"
    stamp = venv / ".pins"
    cache.mkdir(parents=True, exist_ok=True)
    with open(cache / ".mavproxy.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if exe.exists() and stamp.exists() and stamp.read_text() == "\n".join(MAVPROXY_PINS):
            return exe
        tmp = venv.with_name(venv.name + ".partial")
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.rmtree(venv, ignore_errors=True)
        # built where it will live (a venv's scripts name their interpreter by absolute path), then stamped
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, capture_output=True, timeout=120)
        pip = subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--no-deps",
                              *MAVPROXY_PINS], capture_output=True, text=True, timeout=600)
        if pip.returncode != 0:
            shutil.rmtree(venv, ignore_errors=True)
            pytest.skip(f"MAVProxy could not be installed into {venv}: {pip.stderr.strip()[-300:]}")
        stamp.write_text("\n".join(MAVPROXY_PINS))
    return exe


class MAVProxy:
    """``mavproxy.py`` headless (no console, map or GUI), driven line by line on its stdin, its output kept."""

    def __init__(self, exe: Path, master: str, workdir: Path) -> None:
        workdir.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(
            [str(exe), f"--master={master}", "--source-system=255", f"--state-basedir={workdir}"],
            cwd=workdir, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env={**os.environ, "HOME": str(workdir)},  # no ~/.mavinit.scr, ~/.mavproxy/signing.keys of the user's
            start_new_session=True)
        self.lines: list[str] = []
        self._pos = 0  # lines up to here were searched by expect()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for ln in self.proc.stdout:
            self.lines.append(ln.rstrip())

    def cmd(self, line: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout_s: float = 20.0, since: int | None = None) -> re.Match[str]:
        """The first output line matching ``pattern`` from line ``since`` on (default: the first not yet
        searched); a guard against a hang, not a verdict on speed."""
        i = self._pos if since is None else since
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            while i < len(self.lines):
                m = re.search(pattern, self.lines[i])
                i += 1
                if m is not None:
                    self._pos = max(self._pos, i)
                    return m
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy said nothing matching {pattern!r} in {timeout_s:g} s:\n"
                             + "\n".join(self.lines[-40:]))

    def heartbeat_mode(self) -> int:
        """custom_mode of the newest HEARTBEAT MAVProxy took (``status HEARTBEAT``)."""
        self.cmd("status HEARTBEAT")
        return int(self.expect(r"HEARTBEAT \{.*custom_mode : (\d+)").group(1))

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()  # MAVProxy's SIGTERM handler exits cleanly
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.mark.timeout(240)
def test_mavproxy_signing_setup_keys_the_vehicle_its_signed_mode_command_is_obeyed_and_unsigned_ones_refused(
        tmp_path, systems):
    """MAVProxy's `signing setup PASSPHRASE` keys the running vehicle (the sim bridge holds the same key, made by
    `gcs signing keygen --passphrase`); MAVProxy then hears only the vehicle's signed frames and its signed
    `mode ALT_HOLD` is ACCEPTED: the heartbeat says DEPTH_HOLD and the sim's truth holds HOLD_DEPTH_M, not the
    mission's depth. The same MAVProxy unsigned (`signing disable`) is refused: its `mode SURFACE` gets no answer,
    the heartbeat and the truth stay in depth hold; keyed again (a new link id), its command is ACCEPTED again."""
    exe = mavproxy_exe()
    key_path = tmp_path / "signing.key"
    kg = subprocess.run([sys.executable, "-m", "cagetrack.app", "gcs", "signing", "keygen", str(key_path),
                         "--passphrase"], input=f"{PASSPHRASE}\n{PASSPHRASE}\n", capture_output=True, text=True,
                        timeout=60)
    assert kg.returncode == 0, kg.stderr
    scenario = tmp_path / "mission.toml"
    text = re.sub(r"(?m)^duration_s = .*$", "duration_s = 26.0", find_scenario("sea-trial").read_text())
    # the mission would dive to MISSION_M; depth hold holds HOLD_M; a lost-heartbeat failsafe must not act first
    scenario.write_text(text.replace("MIS_DEPTH_M = 3.0", f"MIS_DEPTH_M = {MISSION_M}\nHOLD_DEPTH_M = {HOLD_M}\n"
                                                          "FS_GCS_TIMEOUT = 30.0"))
    port = free_port()
    state = tmp_path / "agent-state"
    system = start_system(transport_string("udp"), tmp_path / "run", str(scenario), realtime=True, gcs=False,
                          agent_args=("--ground", f"udpout:127.0.0.1:{port}", "--state-dir", str(state)),
                          sim_args=("--signing-key", str(key_path)))
    systems.append(system)
    mp = MAVProxy(exe, f"udpin:127.0.0.1:{port}", tmp_path / "mavproxy")
    try:
        mp.expect(r"Detected vehicle 1:1", 30.0)
        mp.cmd(f"signing setup {PASSPHRASE}")  # SETUP_SIGNING (unsigned: the vehicle has no key yet), then signs
        mp.expect(r"AP: signing on: key " + sg.key_id(sg.read_key_file(key_path)))  # a signed STATUSTEXT, heard
        mp.expect(r"Mode AUTO", 30.0, since=0)  # the mission flies: the vehicle has sensor steps (signed ones)
        mp.cmd("mode ALT_HOLD")  # pymavlink's name for custom_mode 2, cagetrack's depth hold
        mp.expect(r"COMMAND_ACK: DO_SET_MODE: ACCEPTED")
        mp.expect(r"Mode ALT_HOLD")
        t_hold = time.monotonic()
        assert mp.heartbeat_mode() == 2
        time.sleep(max(0.0, t_hold + 8.0 - time.monotonic()))  # in depth hold a while (the truth shows it)
        mp.cmd("signing disable")  # the same ids, the same socket: only the signature is missing
        mp.expect(r"Disabled signing")
        unsigned_from = len(mp.lines)
        mp.cmd("mode SURFACE")
        time.sleep(3.0)  # the answer it would get (ACK, heartbeats in SURFACE) has time to come
        unsigned_said = mp.lines[unsigned_from:]
        mp.cmd(f"signing key {PASSPHRASE}")  # keyed again: verifies the vehicle's frames, signs as a new link
        mp.expect(r"Setup signing key")
        assert mp.heartbeat_mode() == 2
        mp.cmd("mode ALT_HOLD")  # the mode already active: ACCEPTED, nothing re-entered; both ways signed again
        mp.expect(r"COMMAND_ACK: DO_SET_MODE: ACCEPTED")
        assert system.wait_sim(120.0) == 0
    finally:
        mp.close()
    codes = system.close()
    assert not any("COMMAND_ACK" in ln or ln.endswith("Mode SURFACE") for ln in unsigned_said)  # no answer, no mode
    assert codes["agent"] == 0
    agent_log = system.log_path("agent").read_text()
    dropped = dict(re.findall(r"(ground\.\w+)=(\d+)", agent_log.split("frames dropped:")[-1]))
    assert int(dropped.get("ground.unsigned", 0)) >= 2  # the mode command and MAVProxy's heartbeats
    assert len(re.findall(r"mode mission -> depth_hold \(ground station 255/\d+ DO_SET_MODE\)", agent_log)) == 1
    assert "-> surface (ground station" not in agent_log  # the unsigned SURFACE never obeyed
    key = sg.read_key_file(key_path)
    assert sg.read_key_file(state / sg.KEY_FILE) == key  # MAVProxy's passphrase key is ours
    ours = [p for p in (tmp_path / "run").rglob("*") if p.is_file() and (key in p.read_bytes()
                                                                           or key.hex().encode() in p.read_bytes())]
    assert ours == []  # no log or trace of ours holds it; MAVProxy's own mav.tlog does (docs/security.md)

    tr = read_trace(system.trace_path)
    late = tr["t_s"] > tr["t_s"][-1] - 6.0
    assert abs(float(np.mean(tr["depth_m"][late])) - HOLD_M) < 0.4  # held: not surfaced, not at the mission's 5 m
    assert np.min(tr["depth_m"][late]) > 0.8
