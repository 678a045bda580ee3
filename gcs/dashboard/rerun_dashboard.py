"""The live Rerun dashboard of the ground station.

One entity subtree per vehicle, so a fleet shows side by side::

    vehicles/<sysid>/depth/{vehicle,cage,setpoint,target,command}   m, NED down
    vehicles/<sysid>/error/tracking                                 m (depth - target)
    vehicles/<sysid>/planes/{angle,limit_hi,limit_lo}               rad (limits drawn: +-0.4, or the
                                                                    vehicle's PLANES_LIM_RAD once read)
    vehicles/<sysid>/attitude/{pitch,pitch_rate}                    rad, rad/s
    vehicles/<sysid>/controller/{ucomp,ufb,xcom1,xcom2,sigma}       controller internals
    vehicles/<sysid>/mode                                           custom_mode number (step line)
    vehicles/<sysid>/events                                         text log (mode changes, handoff, ...)
    vehicles/<sysid>/link/{loss_pct,rate_hz,latency_ms}             link health

Timelines: ``vehicle_time`` (the vehicle's clock, from the messages' ``time_boot_ms``) and
``wall_time`` (arrival at the ground station). The blueprint (one column per vehicle) is sent
from code whenever a vehicle appears, so the layout is right the first time.

Three ways to view, the recording (``.rrd``) is always written:

``record``  only the ``.rrd`` file;
``serve``   also a gRPC server on 127.0.0.1 plus rerun's web viewer over HTTP: open the URL
            :attr:`Dashboard.web_url` in a browser;
``spawn``   also rerun's native viewer (needs a display), listening on 127.0.0.1 only.
"""

from __future__ import annotations

import logging
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any
from urllib.parse import quote

import rerun as rr
import rerun.blueprint as rrb

from cagetrack.errors import CagetrackError
from cagetrack.params import PLANES_LIMIT_DEFAULT_RAD
from gcs.dashboard.telemetry import Reading

log = logging.getLogger("gcs.dashboard.rerun_dashboard")
VIEWS = ("record", "serve", "spawn")
APP_ID = "cagetrack"
VEHICLE_TIMELINE = "vehicle_time"
WALL_TIMELINE = "wall_time"

#: reading channel -> (entity path under vehicles/<sysid>/, legend name, RGB)
CHANNEL_PATHS: dict[str, tuple[str, str, tuple[int, int, int]]] = {
    "depth_m": ("depth/vehicle", "vehicle depth", (30, 90, 220)),
    "cage_m": ("depth/cage", "cage depth (sensor)", (220, 40, 40)),
    "setpoint_m": ("depth/setpoint", "setpoint sent", (240, 150, 40)),
    "target_m": ("depth/target", "tracked target (predicted)", (150, 60, 200)),
    "command_m": ("depth/command", "controller command", (120, 120, 120)),
    "error_m": ("error/tracking", "tracking error", (30, 160, 60)),
    "planes_rad": ("planes/angle", "planes", (20, 20, 20)),
    "pitch_rad": ("attitude/pitch", "pitch", (30, 150, 30)),
    "pitch_rate_rad_s": ("attitude/pitch_rate", "pitch rate", (200, 120, 0)),
    "ucomp_rad": ("controller/ucomp", "compensator", (90, 90, 200)),
    "ufb_rad": ("controller/ufb", "state feedback", (200, 90, 90)),
    "xcom1": ("controller/xcom1", "xcom1", (60, 160, 160)),
    "xcom2": ("controller/xcom2", "xcom2", (160, 160, 60)),
    "sigma": ("controller/sigma", "sliding surface", (160, 60, 160)),
    "mode": ("mode", "mode (custom_mode)", (40, 40, 160)),
    "loss_pct": ("link/loss_pct", "packet loss %", (220, 40, 40)),
    "rate_hz": ("link/rate_hz", "frames/s", (30, 90, 220)),
    "latency_ms": ("link/latency_ms", "latency ms", (30, 160, 60)),
    "drop_rate_pct": ("link/drop_rate_pct", "frames dropped by the vehicle %", (160, 60, 20)),
    "errors_comm": ("link/errors_comm", "frames dropped by the vehicle", (120, 40, 120)),
}
LIMIT_PATHS = ("planes/limit_hi", "planes/limit_lo")


def blueprint(sysids: Iterable[int]) -> rrb.Blueprint:
    """The layout: one column per vehicle (depth, error, planes, attitude, mode, link, events)."""
    columns: list[Any] = []
    for s in sorted(sysids):
        root = f"vehicles/{s}"
        columns.append(rrb.Vertical(
            rrb.TimeSeriesView(origin=f"{root}/depth", name=f"vehicle {s}: depth vs cage (m, down)"),
            rrb.TimeSeriesView(origin=f"{root}/error", name=f"vehicle {s}: tracking error (m)"),
            rrb.TimeSeriesView(origin=f"{root}/planes", name=f"vehicle {s}: planes (rad, limits +-0.4)"),
            rrb.TimeSeriesView(origin=f"{root}/attitude", name=f"vehicle {s}: pitch (rad), pitch rate (rad/s)"),
            rrb.TimeSeriesView(origin=f"{root}/mode", name=f"vehicle {s}: mode"),
            rrb.TimeSeriesView(origin=f"{root}/link", name=f"vehicle {s}: link health (loss %, frames/s, ms)"),
            rrb.TextLogView(origin=f"{root}/events", name=f"vehicle {s}: events"),
            row_shares=[3, 2, 2, 2, 1, 2, 2],
            name=f"vehicle {s}",
        ))
    if not columns:
        columns.append(rrb.TextLogView(origin="/", name="waiting for vehicles"))
    return rrb.Blueprint(rrb.Horizontal(*columns), rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline=VEHICLE_TIMELINE, play_state="following"))


def spawn_viewer(port: int, timeout_s: float = 15.0) -> subprocess.Popen:
    """Start rerun's native viewer listening on 127.0.0.1:``port`` and wait until it accepts connections.

    Raises CagetrackError without a display (DISPLAY / WAYLAND_DISPLAY unset) or if the viewer
    exits or does not come up, saying what to use instead.
    """
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise CagetrackError("no display for the native viewer (DISPLAY and WAYLAND_DISPLAY are unset): use "
                             "--view serve and open the printed URL in a browser, or --view record")
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    errlog = tempfile.TemporaryFile()  # a file, not a pipe: a long-running viewer must never block on it
    proc = subprocess.Popen([exe, "--port", str(port), "--bind", "127.0.0.1", "--hide-welcome-screen"],
                            stdout=subprocess.DEVNULL, stderr=errlog, start_new_session=True)
    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            errlog.seek(0)
            lines = errlog.read().decode("utf-8", "replace").splitlines()
            why = [ln.strip() for ln in lines if "Error" in ln or "panicked" in ln][-2:] or lines[-2:]
            raise CagetrackError(f"the native rerun viewer exited ({proc.returncode}): {' '.join(why)}; "
                                 "use --view serve (browser) or --view record")
        if time.monotonic() > deadline:
            break
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                pass
        except OSError:
            time.sleep(0.1)
            continue
        # Its gRPC server is up before its window: a viewer that cannot open one exits right after.
        try:
            proc.wait(timeout=3.0)
        except subprocess.TimeoutExpired:
            return proc
        deadline = 0.0
    proc.kill()
    raise CagetrackError(f"the native rerun viewer did not listen on 127.0.0.1:{port} within {timeout_s:g} s; "
                         "use --view serve (browser) or --view record")


class Dashboard:
    """Logs readings of every vehicle to rerun: always to an ``.rrd``, optionally to a viewer.

    Parameters
    ----------
    rrd_path : Path
        The recording; a new file (an existing one is refused, never overwritten).
    view : {"record", "serve", "spawn"}
    grpc_port, web_port : int
        Ports of the gRPC server and the web viewer (``serve``), on 127.0.0.1; ``grpc_port``
        is also the native viewer's port (``spawn``).
    """

    def __init__(self, rrd_path: Path, view: str = "record", grpc_port: int = 9876, web_port: int = 9090,
                 recording_id: str | None = None) -> None:
        if view not in VIEWS:
            raise CagetrackError(f"unknown dashboard view {view!r}; use one of {', '.join(VIEWS)}")
        rrd_path = Path(rrd_path)
        if rrd_path.exists():
            raise CagetrackError(f"{rrd_path} exists; recordings are never overwritten: choose a new name")
        rrd_path.parent.mkdir(parents=True, exist_ok=True)
        self.rrd_path = rrd_path
        self.view = view
        self.viewer: subprocess.Popen | None = None
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id or f"cagetrack-{time.time_ns()}")
        sinks: list = [rr.FileSink(str(rrd_path))]
        self.grpc_url = ""
        self.web_url = ""
        if view == "serve":
            server = rr.GrpcServerSink(bind_ip="127.0.0.1", port=grpc_port)
            sinks.append(server)
            self.grpc_url = server.uri
        elif view == "spawn":
            self.viewer = spawn_viewer(grpc_port)
            self.grpc_url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
            sinks.append(rr.GrpcSink(self.grpc_url))
        self.rec.set_sinks(*sinks)
        if view == "serve":
            rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=self.grpc_url)
            self.web_url = f"http://127.0.0.1:{web_port}/?url={quote(self.grpc_url, safe='')}"
        self.sysids: list[int] = []
        self.planes_limit_rad: dict[int, float] = {}
        self.rec.send_blueprint(blueprint([]))

    def add_vehicle(self, sysid: int) -> None:
        """Declare a vehicle's series (names, colours, limit lines) and resend the layout."""
        if sysid in self.sysids:
            return
        self.sysids.append(sysid)
        root = f"vehicles/{sysid}"
        for channel, (path, name, colour) in CHANNEL_PATHS.items():
            style = rr.SeriesLines(colors=[colour], names=[name])
            if channel == "mode":
                style = rr.SeriesLines(colors=[colour], names=[name], interpolation_mode="StepAfter")
            self.rec.log(f"{root}/{path}", style, static=True)
        for path, name in zip(LIMIT_PATHS, ("+0.4 rad limit", "-0.4 rad limit"), strict=True):
            self.rec.log(f"{root}/{path}", rr.SeriesLines(colors=[[230, 60, 60]], names=[name], widths=[1.0]),
                         static=True)
        self.rec.send_blueprint(blueprint(self.sysids))

    def log(self, readings: Iterable[Reading], t_wall: float | None = None) -> None:
        """Log readings (from :meth:`gcs.dashboard.telemetry.Fleet.feed`)."""
        t_wall = time.time() if t_wall is None else t_wall
        for r in readings:
            if r.sysid not in self.sysids:
                self.add_vehicle(r.sysid)
            self.rec.set_time(VEHICLE_TIMELINE, duration=r.t_s)
            self.rec.set_time(WALL_TIMELINE, timestamp=t_wall)
            root = f"vehicles/{r.sysid}"
            if r.channel == "planes_limit_rad":
                self.planes_limit_rad[r.sysid] = float(r.value)
                continue
            if r.channel == "event":
                self.rec.log(f"{root}/events", rr.TextLog(str(r.value), level=r.level))
                continue
            entry = CHANNEL_PATHS.get(r.channel)
            if entry is None:
                continue
            self.rec.log(f"{root}/{entry[0]}", rr.Scalars(float(r.value)))
            if r.channel == "planes_rad":
                lim = self.planes_limit_rad.get(r.sysid, PLANES_LIMIT_DEFAULT_RAD)
                self.rec.log(f"{root}/{LIMIT_PATHS[0]}", rr.Scalars(lim))
                self.rec.log(f"{root}/{LIMIT_PATHS[1]}", rr.Scalars(-lim))

    def close(self) -> None:
        """Flush the recording to disk and stop serving (a viewer that went away loses nothing on disk)."""
        try:
            self.rec.flush(timeout_sec=10.0)
        except RuntimeError as exc:  # the gRPC peer (spawned viewer) is gone; the FileSink still flushed
            log.warning("dashboard viewer unreachable at close: %s", exc)
        self.rec.disconnect()
