"""Link benchmark: lockstep speed of the 150 s sea-trial mission over UDP and Zenoh beside a bare
baseline measured in the same invocation, and the setpoint-to-planes latency in real time.

Three real processes on loopback each run (gcs.station.launch.start_system).

- Lockstep speed: the sea trial's steps after the first, divided by the sim bridge's wall time
  from the first step's reply to the last (process start-up and the first step's wait for the
  vehicle excluded), median of ``--runs`` runs.
- Bare baseline (``--runs`` runs too, alternating with the product's): three processes with
  plain pymavlink and no logic move the product's frames of each step: sensor -> agent (the
  three HIL frames), cage -> ground -> agent (LOCAL_POSITION_NED, relayed as
  SET_POSITION_TARGET_LOCAL_NED), planes -> sim (HIL_ACTUATOR_CONTROLS) and the vehicle's
  telemetry set to the ground (12 frames, as the product sends at 8 Hz), each frame its own
  datagram (pymavlink's ``mav.send``); over UDP with mavutil connections on the product's
  ports, over Zenoh with the product's key expressions and session layout (the ground
  station listens, the other two connect to it as clients), one subscriber per process read
  by blocking ``recv`` in the main thread. The product's speed is printed as a share of it,
  and of the bare run without the telemetry (``--bare-telemetry`` off).
- Latency (real time, ``--rt-seconds`` of the mission): for each step, the wall time from
  the sim bridge sending the cage sensor reading (and the HIL sensor step) to the arrival
  of the planes command computed with it. The cage reading travels sim -> gcs -> vehicle
  as a setpoint, the planes vehicle -> sim; both ends are the sim bridge's clock. Printed:
  median, p90, p99, max and the late steps (no reply by the step's deadline), with their
  mission times, and the machine's stalls during the run (:class:`StallProbe`: gaps over 20 ms
  in a real-time thread's 1 ms sleep, on the mission's time, and the hypervisor's steal time).

Usage: ``.venv/bin/python benchmarks/bench_link.py [--runs 3] [--rt-seconds 30] [--skip-rt]``
"""

from __future__ import annotations

import argparse
import os
import re
import select
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cagetrack import messages as mm  # noqa: E402
from cagetrack.scenario import find_scenario, load_scenario  # noqa: E402
from gcs.station.demo import read_trace  # noqa: E402
from gcs.station.launch import free_port, start_system, transport_string  # noqa: E402

DT_S = 0.125
#: NAMED_VALUE_FLOATs the bare agent sends per step: with the six fixed frames and the target, 12 telemetry
#: frames, as the product's agent sends on the sea trial (15,903 frames for 1,200 steps: 1 actuator reply,
#: 12.2 telemetry frames and the 1 Hz heartbeats and SYS_STATUS a step)
BARE_NAMED = ("error_m", "command_m", "ucomp_rad", "ufb_rad", "sigma")


def lockstep_speed(kind: str, out: Path) -> float:
    """x real time of one lockstep sea-trial run (the steps after the first)."""
    system = start_system(transport_string(kind), out, "sea-trial")
    try:
        if system.wait_sim(300.0) != 0:
            raise RuntimeError(f"sim bridge failed, see {system.log_path('sim')}")
    finally:
        system.close()
    text = system.log_path("sim").read_text()
    m = re.search(r"the (\d+) steps after the first took ([0-9.]+) s wall", text)
    if m is None:  # a sim bridge from before that line (a "before" figure): every step, start-up included
        m = re.search(r"scenario complete: (\d+) steps.*stepping took ([0-9.]+) s wall", text)
    assert m is not None, text[-2000:]
    return int(m.group(1)) * DT_S / float(m.group(2))


# --- the bare baseline: three processes, plain pymavlink, no logic ---------------------------

def _telemetry(t_s: float) -> list:
    return mm.telemetry_msgs(t_s, 3.0, 0.01, 0.0, 0.0, 0.0, dict.fromkeys(BARE_NAMED, 0.1), (3.0, 0.0))


class _Zenoh:
    """The product's session layout: the ground station listens, the others connect as clients."""

    def __init__(self, port: int, listen: bool, sub_key: str | None) -> None:
        import json

        import zenoh

        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"' if listen else '"client"')
        conf.insert_json5("listen/endpoints" if listen else "connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.sub = (self.session.declare_subscriber(sub_key, zenoh.handlers.FifoChannel(4096))
                    if sub_key else None)

    def sender(self, key: str, sysid: int, compid: int):
        """A pymavlink encoder whose every frame is one put on ``key`` (a publisher with Zenoh's defaults, as the
        product's)."""
        pub = self.session.declare_publisher(key)

        class _W:
            def write(self, buf: bytes) -> None:
                pub.put(bytes(buf))

        return mavlink.MAVLink(_W(), srcSystem=sysid, srcComponent=compid)


def _bare_sim(transport: str, port: int, steps: int) -> None:
    key = "cagetrack/1/mavlink/"
    if transport == "udp":
        from pymavlink import mavutil

        hil = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port + 10}", source_system=1,
                                         source_component=mm.SIM_COMPID, dialect="common")
        cage = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port + 1}", source_system=mm.CAGE_SYSID,
                                          source_component=mm.CAGE_COMPID, dialect="common")
        hil_tx, cage_tx = hil.mav, cage.mav

        def replies(timeout_s: float) -> list:
            out = []
            if select.select([hil.fd], [], [], timeout_s)[0]:
                while (m := hil.recv_msg()) is not None:
                    out.append(m)
            return out
    else:
        z = _Zenoh(port, False, key + "veh2sim")
        hil_tx = z.sender(key + "sim2veh", 1, mm.SIM_COMPID)
        cage_tx = z.sender(key + "cage2gcs", mm.CAGE_SYSID, mm.CAGE_COMPID)
        parser = mm.new_mav(255, 0)

        def replies(timeout_s: float) -> list:
            assert z.sub is not None
            if timeout_s < 1.0:  # the first step, the vehicle perhaps not up yet: poll
                end = time.monotonic() + timeout_s
                s = z.sub.try_recv()
                while s is None and time.monotonic() < end:
                    time.sleep(0.001)
                    s = z.sub.try_recv()
            else:
                s = z.sub.recv()
            return (parser.parse_buffer(s.payload.to_bytes()) or []) if s is not None else []

    first = 0.0
    for k in range(steps):
        t_s = k * DT_S
        t_us = mm.us(t_s)
        done = False
        while not done:  # (sent again only when nothing comes: the vehicle was not up yet)
            for m in mm.hil_sensor_msgs(t_s, 3.0, 0.0, 0.0, 0.0):
                hil_tx.send(m)
            cage_tx.send(mm.cage_sensor_msg(t_s, 3.0, 0.0))
            while not done and (got := replies(0.25 if k == 0 else 30.0)):
                done = any(m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == t_us for m in got)
        if k == 0:
            first = time.monotonic()
    print(f"the {steps - 1} steps after the first took {time.monotonic() - first:.3f} s wall", flush=True)


def _bare_gcs(transport: str, port: int) -> None:
    key = "cagetrack/1/mavlink/"
    if transport == "udp":
        from pymavlink import mavutil

        ground = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=mm.GCS_SYSID,
                                            source_component=mm.GCS_COMPID, dialect="common")
        cage = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port + 1}", source_system=mm.GCS_SYSID,
                                          source_component=mm.GCS_COMPID, dialect="common")
        conns = {ground.fd: ground, cage.fd: cage}
        while True:
            for fd in select.select(list(conns), [], [], 1.0)[0]:
                c = conns[fd]
                while (m := c.recv_msg()) is not None:
                    if c is cage and m.get_type() == "LOCAL_POSITION_NED":
                        ground.mav.send(mm.setpoint_msg(1, m.z, m.vz, m.time_boot_ms / 1e3))
    z = _Zenoh(port, True, key + "$*2gcs")
    tx = z.sender(key + "gcs2veh", mm.GCS_SYSID, mm.GCS_COMPID)
    parser = mm.new_mav(255, 0)
    assert z.sub is not None
    while True:
        s = z.sub.recv()
        for m in parser.parse_buffer(s.payload.to_bytes()) or []:
            if m.get_type() == "LOCAL_POSITION_NED" and m.get_srcSystem() == mm.CAGE_SYSID:
                tx.send(mm.setpoint_msg(1, m.z, m.vz, m.time_boot_ms / 1e3))


def _bare_agent(transport: str, port: int, telemetry: bool) -> None:
    key = "cagetrack/1/mavlink/"
    ids = (1, mm.VEHICLE_COMPID)
    if transport == "udp":
        from pymavlink import mavutil

        hil = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port + 10}", source_system=ids[0],
                                         source_component=ids[1], dialect="common")
        ground = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=ids[0],
                                            source_component=ids[1], dialect="common")
        hil_tx, ground_tx = hil.mav, ground.mav
        conns = {hil.fd: hil, ground.fd: ground}

        def frames() -> list:
            out = []
            for fd in select.select(list(conns), [], [], 0.5)[0]:
                while (m := conns[fd].recv_msg()) is not None:
                    out.append(m)
            return out
    else:
        z = _Zenoh(port, False, key + "$*2veh")
        hil_tx = z.sender(key + "veh2sim", *ids)
        ground_tx = z.sender(key + "veh2gcs", *ids)
        parser = mm.new_mav(255, 0)

        def frames() -> list:
            assert z.sub is not None
            return parser.parse_buffer(z.sub.recv().payload.to_bytes()) or []

    sensor: dict[int, int] = {}
    setpoints: set[int] = set()
    answered: set[int] = set()
    heard_ground, last_hb = False, 0.0
    while True:
        if not heard_ground and time.monotonic() - last_hb > 0.3:
            ground_tx.send(mm.heartbeat_other(0))  # the ground station's udpin learns where the setpoints go
            last_hb = time.monotonic()
        for m in frames():
            kind = m.get_type()
            if kind in mm.HIL_STEP_MESSAGES:
                t_us = mm.stamp_us(m)
                if t_us in answered:  # a resend of a step taken: the same answer
                    if kind == "HIL_SENSOR":
                        hil_tx.send(mm.actuator_msg(t_us, 0.0))
                    continue
                sensor[t_us] = sensor.get(t_us, 0) + 1
            elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                setpoints.add(m.time_boot_ms)
                heard_ground = True
        for t_us in sorted(sensor):
            if sensor[t_us] >= 3 and t_us // 1000 in setpoints:
                del sensor[t_us]
                setpoints.discard(t_us // 1000)
                answered.add(t_us)
                hil_tx.send(mm.actuator_msg(t_us, 0.0))
                if telemetry:
                    for m in _telemetry(t_us / 1e6):
                        ground_tx.send(m)


def _wait_tcp(port: int, proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """Return once the bare ground station's Zenoh listener accepts TCP (the clients fail if they come first)."""
    import socket

    end = time.monotonic() + timeout_s
    while time.monotonic() < end and proc.poll() is None:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise RuntimeError(f"bare ground station not listening on {port}")


def bare_speed(kind: str, steps: int, telemetry: bool, out: Path) -> float:
    """x real time of one bare lockstep run of ``steps`` steps (the steps after the first)."""
    port = free_port(13) if kind == "udp" else free_port()
    me = [sys.executable, str(Path(__file__).resolve()), "--bare-role"]
    env = dict(os.environ, PYTHONUNBUFFERED="1", **({"MAVLINK20": "1"} if kind == "udp" else {}))
    out.mkdir(parents=True, exist_ok=True)
    procs = []
    try:
        for role in ("gcs", "agent", "sim"):
            args = [*me, role, "--bare-transport", kind, "--bare-port", str(port), "--bare-steps", str(steps)]
            if role == "agent" and not telemetry:
                args.append("--bare-no-telemetry")
            log = open(out / f"bare-{role}.log", "w")
            procs.append(subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=env,
                                          start_new_session=True))
            log.close()
            if role == "gcs" and kind == "zenoh":
                _wait_tcp(port, procs[0])
            time.sleep(0.3)
        if procs[-1].wait(timeout=600) != 0:
            raise RuntimeError(f"bare sim failed: {(out / 'bare-sim.log').read_text()[-2000:]}")
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
                p.wait()
    m = re.search(r"the (\d+) steps after the first took ([0-9.]+) s wall", (out / "bare-sim.log").read_text())
    assert m is not None
    return int(m.group(1)) * DT_S / float(m.group(2))


# --- real time -----------------------------------------------------------------------------

def short_scenario(seconds: float, tmp: Path) -> Path:
    """The sea-trial scenario cut to ``seconds`` (a copy; the shipped file is untouched)."""
    text = find_scenario("sea-trial").read_text()
    doc = tomllib.loads(text)
    assert "duration_s" in doc["scenario"]
    path = tmp / "sea-trial-short.toml"
    path.write_text(re.sub(r"duration_s = [0-9.]+", f"duration_s = {seconds}", text))
    return path


class StallProbe:
    """A thread at SCHED_FIFO priority 5 (below the product's 10) sleeping 1 ms in a loop: every gap over
    ``gap_s`` is a time nothing of ours could run (the machine itself stalled), with the hypervisor's steal
    time (``/proc/stat``) that passed meanwhile."""

    def __init__(self, gap_s: float = 0.020) -> None:
        import threading

        self.gap_s = gap_s
        self.gaps: list[tuple[float, float]] = []  # (wall time.time() at the gap's end, gap s)
        self.steal0 = self._steal()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @staticmethod
    def _steal() -> int:
        try:
            with open("/proc/stat") as f:
                return int(f.readline().split()[8])
        except (OSError, IndexError, ValueError):
            return 0

    def _run(self) -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))
        except (OSError, AttributeError):
            pass  # (normally scheduled: it then also sees the load's waits)
        last = time.monotonic()
        while not self._stop.is_set():
            time.sleep(0.001)
            now = time.monotonic()
            if now - last > self.gap_s:
                self.gaps.append((time.time(), now - last))
            last = now

    def stop(self) -> int:
        """Stop; the steal ticks (1/100 s) that passed."""
        self._stop.set()
        self._thread.join(2)
        return self._steal() - self.steal0


def _mission_wall0(tlog: Path) -> float | None:
    """Wall time of the mission's t = 0: the earliest (arrival - t) of the vehicle's ATTITUDE in the .tlog."""
    from pymavlink import mavutil

    if not tlog.exists():
        return None
    m = mavutil.mavlink_connection(str(tlog), dialect="common")
    best = None
    while (x := m.recv_match(type="ATTITUDE", blocking=False)) is not None:
        w = x._timestamp - x.time_boot_ms / 1e3
        best = w if best is None else min(best, w)
    m.close()
    return best


def realtime_latency(kind: str, scenario: Path, out: Path) -> tuple[np.ndarray, int, int]:
    """Setpoint-to-planes latencies (s) of the steps answered in time, late steps, steps."""
    seconds = load_scenario(str(scenario)).duration_s
    probe = StallProbe()
    system = start_system(transport_string(kind), out, str(scenario), realtime=True)
    try:
        if system.wait_sim(seconds + 120.0) != 0:
            raise RuntimeError(f"sim bridge failed, see {system.log_path('sim')}")
    finally:
        system.close()
        steal = probe.stop()
    tr = read_trace(system.trace_path)
    lat = tr["sp_to_planes_s"]
    late = np.asarray(tr["late"], dtype=bool)
    if late.any():  # which steps: the first ones (start-up) or in the run
        print(f"         {kind} late steps at t = {', '.join(f'{t:.3f}' for t in tr['t_s'][late])} s", flush=True)
    w0 = _mission_wall0(system.tlog_path)
    if w0 is not None:
        gaps = [(w - w0, g) for w, g in probe.gaps if w >= w0]
        print(f"         {kind} machine stalls over {probe.gap_s * 1e3:.0f} ms (a FIFO probe thread's sleep): "
              f"{', '.join(f'{g * 1e3:.0f} ms ending at t = {t:.2f} s' for t, g in gaps) or 'none'}; "
              f"steal time {steal / 100:.2f} s", flush=True)
    return lat[np.isfinite(lat)], int(late.sum()), int(tr["t_s"].size)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--rt-seconds", type=float, default=30.0)
    ap.add_argument("--skip-rt", action="store_true", help="lockstep only")
    ap.add_argument("--skip-lockstep", action="store_true", help="real time only")
    ap.add_argument("--transports", default="udp,zenoh")
    ap.add_argument("--keep", type=Path, help="keep the runs' outputs (logs, traces) in this folder")
    ap.add_argument("--bare-role", choices=("sim", "gcs", "agent"), help=argparse.SUPPRESS)
    ap.add_argument("--bare-transport", help=argparse.SUPPRESS)
    ap.add_argument("--bare-port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--bare-steps", type=int, default=1200, help=argparse.SUPPRESS)
    ap.add_argument("--bare-no-telemetry", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.bare_role is not None:
        if args.bare_role == "sim":
            _bare_sim(args.bare_transport, args.bare_port, args.bare_steps)
        elif args.bare_role == "gcs":
            _bare_gcs(args.bare_transport, args.bare_port)
        else:
            _bare_agent(args.bare_transport, args.bare_port, not args.bare_no_telemetry)
        return
    kinds = args.transports.split(",")
    steps = load_scenario("sea-trial").steps
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir) if args.keep is None else args.keep
        tmp.mkdir(parents=True, exist_ok=True)
        if not args.skip_lockstep:
            print(f"lockstep, 150 s sea-trial mission ({steps} steps), median of {args.runs} runs; "
                  "bare: the same frames, plain pymavlink, no logic, runs alternating with the product's")
            for kind in kinds:
                prod, bare, bare_nt = [], [], []
                for i in range(args.runs):
                    prod.append(lockstep_speed(kind, tmp / f"{kind}-{i}"))
                    bare.append(bare_speed(kind, steps, True, tmp / f"bare-{kind}-{i}"))
                    bare_nt.append(bare_speed(kind, steps, False, tmp / f"bare-nt-{kind}-{i}"))
                p, b, bn = (statistics.median(x) for x in (prod, bare, bare_nt))
                print(f"  {kind:5s}  product {p:6.1f} x real time   bare {b:6.1f} x   share {100 * p / b:5.1f} %   "
                      f"(bare without telemetry {bn:6.1f} x: share {100 * p / bn:5.1f} %)")
                print(f"         runs: product {', '.join(f'{s:.1f}' for s in prod)}; bare "
                      f"{', '.join(f'{s:.1f}' for s in bare)}; bare without telemetry "
                      f"{', '.join(f'{s:.1f}' for s in bare_nt)}")
        if not args.skip_rt:
            sc = short_scenario(args.rt_seconds, tmp)
            print(f"real time, {args.rt_seconds:g} s of the mission: cage reading sent -> planes back at the sim")
            for kind in kinds:
                lat, late, n = realtime_latency(kind, sc, tmp / f"rt-{kind}")
                q = np.percentile(lat, [50, 90, 99]) * 1e3 if lat.size else [float("nan")] * 3
                top = lat.max() * 1e3 if lat.size else float("nan")
                print(f"  {kind:5s}  median {q[0]:6.2f} ms   p90 {q[1]:6.2f} ms   p99 {q[2]:6.2f} ms   "
                      f"max {top:6.2f} ms   late steps {late}/{n}")


if __name__ == "__main__":
    main()
