"""Fuzz benchmark: garbage and hostile frames at the agent's ground and HIL ports while a mission flies.

Three real processes on loopback, in real time (gcs.station.launch.start_system): the sea-trial
mission cut to ``--seconds``. Once the vehicle is in MISSION, one sender thread blasts
``--frames`` datagrams (at ``--rate`` per second, 0: as fast as it can) into the agent's two
sockets: its ground socket (the agent's ground link is udpout to the ground station, so its
port is ephemeral: read from /proc/PID/fd and /proc/net/udp) and its HIL port (P+10). The
same run without fuzz comes first, for comparison.

Frames (a fixed-seed pool, cycled):

- both ports: random bytes; random bytes after a MAVLink 2 start byte; frames with a bad CRC;
  truncated frames; frames with an unknown message id;
- ground: PARAM_SET of every parameter with the value it has (each one redesigns the
  controllers), PARAM_SET of unknown names, SET_MODE to the active mode and to mode 42,
  MISSION_COUNT of 0, 3 and 100 items, COMMAND_LONG with ids no MAV_CMD has, commands and
  PARAM_SETs addressed to other systems;
- HIL: lone HIL_SENSOR frames with random stamps (a step never completes), ground messages.

Nothing here changes the mission if the vehicle does what the protocol says (same values,
same mode, uploads never finished), so the fuzzed run's depth must match the clean one's.

Printed per run: steps late (the sim trace's ``late`` column), the ground's telemetry rate
(ATTITUDE frames per second in the ground station's .tlog, median of 1 s bins), the agent's
RSS (VmRSS) when the fuzz starts, at its peak and at the end, the frames dropped by kind (the
agent's last log line and its last SYS_STATUS), the tracking error from the trace, and the
fuzz rate achieved (with the kernel's UDP receive-buffer drops over the run, system-wide).

Usage: ``.venv/bin/python benchmarks/bench_fuzz.py [--frames 1000000] [--seconds 90] [--rate 0]``
"""

from __future__ import annotations

import argparse
import os
import random
import re
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_link import short_scenario  # noqa: E402

from cagetrack import messages as mm  # noqa: E402
from cagetrack.scenario import load_scenario  # noqa: E402
from gcs.station.demo import read_trace  # noqa: E402
from gcs.station.launch import start_system, transport_string  # noqa: E402

mav = mm.mav


def udp_ports(pid: int) -> set[int]:
    """The local UDP ports of process ``pid`` (its socket inodes matched in /proc/net/udp)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = set()
    for line in Path("/proc/net/udp").read_text().splitlines()[1:]:
        f = line.split()
        if f[9] in inodes:
            ports.add(int(f[1].split(":")[1], 16))
    return ports


def rss_mb(pid: int) -> float:
    """VmRSS of ``pid`` in MB (nan once it is gone)."""
    try:
        m = re.search(r"VmRSS:\s+(\d+) kB", Path(f"/proc/{pid}/status").read_text())
    except OSError:
        return float("nan")
    return int(m.group(1)) / 1024 if m else float("nan")


def rcvbuf_errors() -> int:
    """The kernel's UDP RcvbufErrors (datagrams dropped for a full socket buffer, every socket)."""
    lines = [ln.split() for ln in Path("/proc/net/snmp").read_text().splitlines() if ln.startswith("Udp:")]
    return int(lines[1][lines[0].index("RcvbufErrors")])


def _mangle(rng: random.Random, good: bytes) -> list[tuple[str, bytes]]:
    crc = bytearray(good)
    crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = rng.choice([b"\x39\x30\x00", b"\xf0\xf0\x00", b"\x01\x00\x01"])
    return [("bad_crc", bytes(crc)), ("truncated", good[: rng.randint(1, len(good) - 1)]),
            ("unknown_id", bytes(unknown))]


def fuzz_pool(scenario: Path, size: int, seed: int = 1) -> dict[str, list[tuple[str, bytes]]]:
    """Per port (ground, hil): ``size`` datagrams, each tagged with its kind."""
    from vehicle_agent.step import core_for  # the parameters the agent flies this scenario with

    rng = random.Random(seed)
    enc = mm.new_mav(mm.GCS_SYSID, mm.GCS_COMPID)
    params = dict(core_for(load_scenario(str(scenario))).ctx.params.items())
    known_cmds = set(mav.enums["MAV_CMD"])
    free_cmds = [c for c in range(1000, 65535) if c not in known_cmds]
    mode = int(load_scenario(str(scenario)).mode)

    def pack(m: Any) -> bytes:
        return bytes(m.pack(enc))

    def hostile_ground() -> tuple[str, bytes]:
        k = rng.randrange(7)
        if k == 0:
            name, value = rng.choice(list(params.items()))
            return "param_set_same", pack(mav.MAVLink_param_set_message(1, 1, name.encode(), value,
                                                                        mav.MAV_PARAM_TYPE_REAL32))
        if k == 1:
            return "param_set_unknown", pack(mav.MAVLink_param_set_message(
                1, 1, f"X{rng.randrange(10**6)}".encode(), 1.0, mav.MAV_PARAM_TYPE_REAL32))
        if k == 2:
            return "set_mode", pack(mav.MAVLink_set_mode_message(1, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                                 rng.choice([mode, 42])))
        if k == 3:
            return "mission_count", pack(mav.MAVLink_mission_count_message(1, 1, rng.choice([0, 3, 100]), 0))
        if k == 4:
            return "command_random", pack(mav.MAVLink_command_long_message(1, 1, rng.choice(free_cmds), 0,
                                                                           *([0.0] * 7)))
        if k == 5:
            return "other_system", pack(mav.MAVLink_command_long_message(
                rng.randint(2, 254), 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 19, 0, 0, 0, 0, 0))
        return "other_system", pack(mav.MAVLink_param_set_message(rng.randint(2, 254), 1, b"SMC_ETA", 9.0,
                                                                  mav.MAV_PARAM_TYPE_REAL32))

    def hostile_hil() -> tuple[str, bytes]:
        if rng.random() < 0.5:
            return "hil_sensor_lone", pack(mav.MAVLink_hil_sensor_message(
                rng.randrange(2**63), *([0.0] * 12), 0, 0))
        return hostile_ground()

    pools: dict[str, list[tuple[str, bytes]]] = {}
    for port, hostile in (("ground", hostile_ground), ("hil", hostile_hil)):
        out: list[tuple[str, bytes]] = []
        while len(out) < size:
            r = rng.random()
            if r < 0.25:
                out.append(("random", rng.randbytes(rng.randint(1, 280))))
            elif r < 0.35:
                out.append(("random_magic", b"\xfd" + rng.randbytes(rng.randint(0, 279))))
            elif r < 0.6:
                out.append(rng.choice(_mangle(rng, hostile()[1])))
            else:
                out.append(hostile())
        pools[port] = out
    return pools


@dataclass
class Fuzzer:
    """One thread sending the pools to the agent's two ports, alternately."""

    addrs: dict[str, tuple[str, int]]
    pools: dict[str, list[tuple[str, bytes]]]
    frames: int
    rate_hz: float = 0.0
    sent: int = 0
    by_kind: dict[str, int] = field(default_factory=dict)
    t0: float = 0.0
    t1: float = 0.0
    wall0: float = 0.0
    wall1: float = 0.0
    stop: threading.Event = field(default_factory=threading.Event)

    def start(self) -> threading.Thread:
        th = threading.Thread(target=self._run, daemon=True)
        th.start()
        return th

    def _run(self) -> None:
        import socket

        seqs = {p: [d for _, d in pool] for p, pool in self.pools.items()}
        kinds = {p: [k for k, _ in pool] for p, pool in self.pools.items()}
        counts = {(p, k): 0 for p, pool in self.pools.items() for k, _ in pool}
        n = len(next(iter(seqs.values())))
        self.t0, self.wall0 = time.monotonic(), time.time()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            i = 0
            while self.sent < self.frames and not self.stop.is_set():
                for port, addr in self.addrs.items():
                    j = i % n
                    try:
                        s.sendto(seqs[port][j], addr)
                    except OSError:
                        continue  # ICMP unreachable from a port closing at the end
                    counts[port, kinds[port][j]] += 1
                    self.sent += 1
                i += 1
                if self.rate_hz > 0 and i % 64 == 0:
                    ahead = self.sent / self.rate_hz - (time.monotonic() - self.t0)
                    if ahead > 0:
                        time.sleep(ahead)
        self.t1, self.wall1 = time.monotonic(), time.time()
        self.by_kind = {f"{p}.{k}": c for (p, k), c in sorted(counts.items()) if c}


def telemetry_rate(tlog: Path, t_from: float, t_to: float) -> tuple[float, dict[str, int]]:
    """(median ATTITUDE frames per 1 s wall bin within [t_from, t_to], last SYS_STATUS counts) from a .tlog."""
    from pymavlink import mavutil

    m = mavutil.mavlink_connection(str(tlog))
    stamps, last, peak_drop = [], None, 0
    while (msg := m.recv_match(type=["ATTITUDE", "SYS_STATUS"])) is not None:
        if msg.get_srcSystem() != mm.VEHICLE_SYSID:
            continue
        if msg.get_type() == "ATTITUDE":
            stamps.append(msg._timestamp)
        else:
            last = msg
            peak_drop = max(peak_drop, msg.drop_rate_comm)
    m.close()
    t = np.asarray(stamps)
    t = t[(t >= t_from) & (t <= t_to)]
    bins = np.floor(t - t_from).astype(int)
    whole = int(t_to - t_from)  # whole 1 s bins only
    per_s = np.bincount(bins[bins < whole], minlength=whole) if whole >= 1 else np.array([t.size / (t_to - t_from)])
    sys_status = {} if last is None else {
        "errors_comm": last.errors_comm, "bad_crc": last.errors_count1, "bad_framing": last.errors_count2,
        "unknown_id": last.errors_count3, "refused": last.errors_count4, "peak drop_rate_pct": peak_drop / 100}
    return float(np.median(per_s)) if per_s.size else 0.0, sys_status


@dataclass
class Result:
    late: int
    late_from_fuzz: int
    steps: int
    tel_hz: float
    rss_start_mb: float
    rss_peak_mb: float
    rss_end_mb: float
    rms_err_m: float
    max_err_m: float
    depth: np.ndarray
    dropped_line: str
    sys_status: dict[str, Any]
    agent_log_lines: int
    texts: int
    fuzz: Fuzzer | None = None
    rcvbuf_drops: int = 0


def fly(scenario: Path, out: Path, frames: int, rate_hz: float, pools: dict[str, list[tuple[str, bytes]]]
        ) -> Result:
    """One real-time run, fuzzed with ``frames`` datagrams (0: none) once the vehicle is in MISSION."""
    conn = transport_string("udp")
    hil_port = int(conn.rsplit(":", 1)[1]) + 10
    system = start_system(conn, out, str(scenario), realtime=True)
    fuzzer = None
    try:
        in_mission = system.wait_event(lambda e: e["event"] == "mode" and e["mode"] == "mission", 120.0,
                                       "the vehicle in MISSION")
        pid = system.procs["agent"].pid
        ground_port = next(p for p in udp_ports(pid) if p != hil_port)
        rss = [rss_mb(pid)]
        snmp0 = rcvbuf_errors()
        t_wall0 = time.time()
        if frames:
            fuzzer = Fuzzer({"ground": ("127.0.0.1", ground_port), "hil": ("127.0.0.1", hil_port)}, pools, frames,
                            rate_hz)
            fuzzer.start()
        while system.alive("sim"):
            rss.append(rss_mb(pid))
            time.sleep(0.5)
        rss_end = rss_mb(pid)
        t_wall1 = time.time()
        if fuzzer is not None:
            fuzzer.stop.set()
            time.sleep(0.5)
        snmp1 = rcvbuf_errors()
        if system.wait_sim(10.0) != 0:
            raise RuntimeError(f"sim bridge failed, see {system.log_path('sim')}")
        time.sleep(1.5)  # the ground station's .tlog flush
    finally:
        system.close()
    tr = read_trace(system.trace_path)
    tracking = tr["t_s"] >= 45.0  # the error-space controller tracks from 40 s
    err = tr["error_m"][tracking]
    log_text = system.log_path("agent").read_text()
    dropped = re.findall(r"frames dropped: (.*)", log_text)
    # the telemetry rate while the fuzz lasts (the whole mission for the clean run)
    w0, w1 = (fuzzer.wall0, fuzzer.wall1) if fuzzer is not None else (t_wall0, t_wall1)
    tel_hz, sys_status = telemetry_rate(system.tlog_path, w0, w1)
    texts = sum(1 for e in system.events() if e["event"] == "statustext")
    from_fuzz = tr["t_s"] >= in_mission["t_s"]  # from the fuzz's start (the clean run: the same moment)
    return Result(int(tr["late"].sum()), int(tr["late"][from_fuzz].sum()), int(tr["t_s"].size), tel_hz, rss[0],
                  float(np.nanmax(rss)), rss_end,
                  float(np.sqrt(np.mean(err**2))) if err.size else float("nan"),
                  float(np.max(np.abs(err))) if err.size else float("nan"), tr["depth_m"],
                  dropped[-1] if dropped else "(no summary line)", sys_status, len(log_text.splitlines()), texts,
                  fuzzer, snmp1 - snmp0)


def _med(xs: list[float]) -> float:
    return float(np.median(xs))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1_000_000, help="datagrams to send (both ports together)")
    ap.add_argument("--seconds", type=float, default=90.0, help="length of the sea-trial mission flown (s)")
    ap.add_argument("--rate", type=float, default=0.0, help="datagrams per second (0: as fast as one thread can)")
    ap.add_argument("--runs", type=int, default=1, help="runs of each (clean, fuzzed); medians printed")
    ap.add_argument("--pool", type=int, default=20_000, help="distinct datagrams per port, cycled")
    ap.add_argument("--out", type=Path, default=None, help="keep the runs' logs, traces and .tlogs here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = args.out or Path(tmpdir)
        tmp.mkdir(parents=True, exist_ok=True)
        sc = short_scenario(args.seconds, tmp)
        pools = fuzz_pool(sc, args.pool)  # made once, before every run: the runs start alike
        clean, fuzzed = [], []
        for i in range(args.runs):  # interleaved: a change in the machine's load hits both alike
            clean.append(fly(sc, tmp / f"clean-{i}", 0, 0.0, pools))
            fuzzed.append(fly(sc, tmp / f"fuzz-{i}", args.frames, args.rate, pools))
    print(f"real time, {args.seconds:g} s of the sea-trial mission, agent + sim bridge + ground station on loopback; "
          f"medians of {args.runs} run(s) each")
    for fz in fuzzed:
        f = fz.fuzz
        assert f is not None
        dur = max(f.t1 - f.t0, 1e-9)
        print(f"fuzz: {f.sent} datagrams in {dur:.1f} s = {f.sent / dur:,.0f} /s "
              f"(kernel receive-buffer drops meanwhile, all sockets: {fz.rcvbuf_drops})")
    f = fuzzed[-1].fuzz
    assert f is not None
    print("  sent by kind (last run): " + ", ".join(f"{k}={n}" for k, n in f.by_kind.items()))

    def row(name: str, get: Any, fmt: str) -> None:
        a, b = _med([get(r) for r in clean]), _med([get(r) for r in fuzzed])
        print(f"  {name:34s}{format(a, fmt):>12s}{format(b, fmt):>12s}   (runs: "
              f"{', '.join(format(get(r), fmt) for r in clean)} | {', '.join(format(get(r), fmt) for r in fuzzed)})")

    print(f"  {'':34s}{'clean':>12s}{'fuzzed':>12s}")
    row("steps late, whole run", lambda r: r.late, ".0f")
    row("steps late, from the fuzz's start", lambda r: r.late_from_fuzz, ".0f")
    row("telemetry at ground, ATTITUDE/s", lambda r: r.tel_hz, ".1f")
    row("agent RSS at fuzz start (MB)", lambda r: r.rss_start_mb, ".1f")
    row("agent RSS peak (MB)", lambda r: r.rss_peak_mb, ".1f")
    row("agent RSS at the end (MB)", lambda r: r.rss_end_mb, ".1f")
    row("RSS growth, peak - start (MB)", lambda r: r.rss_peak_mb - r.rss_start_mb, ".1f")
    row("tracking error RMS, t >= 45 s (m)", lambda r: r.rms_err_m, ".4f")
    row("tracking error max, t >= 45 s (m)", lambda r: r.max_err_m, ".4f")
    row("agent log lines", lambda r: r.agent_log_lines, ".0f")
    row("STATUSTEXTs at the ground", lambda r: r.texts, ".0f")
    ref = clean[0].depth

    def diff(r: Result) -> float:
        n = min(ref.size, r.depth.size)
        return float(np.max(np.abs(r.depth[:n] - ref[:n])))

    print(f"  max |depth - depth of clean run 0| (m): clean {', '.join(f'{diff(r):.4f}' for r in clean[1:]) or '-'}"
          f" | fuzzed {', '.join(f'{diff(r):.4f}' for r in fuzzed)}")
    print(f"steps: {clean[0].steps} per run")
    print(f"agent's drop counts (its last log line, last fuzzed run): {fuzzed[-1].dropped_line}")
    print(f"agent's last SYS_STATUS at the ground (last fuzzed run): {fuzzed[-1].sys_status}")


if __name__ == "__main__":
    main()
