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

Rows are batched: each series gathers its readings and goes to rerun as one ``send_columns``
call per flush interval (:data:`FLUSH_S`), since rerun's cost is per call, not per row; a
fleet's flushes are sliced and spread out (:meth:`Dashboard.flush`, docs/performance.md).

Three ways to view, the recording (``.rrd``) is always written:

``record``  only the ``.rrd`` file;
``serve``   also a gRPC server on 127.0.0.1 plus rerun's web viewer over HTTP: open the URL
            :attr:`Dashboard.web_url` in a browser;
``spawn``   also rerun's native viewer (needs a display), listening on 127.0.0.1 only.
"""

from __future__ import annotations

import logging
import math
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

import numpy as np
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
#: Most vehicles given a column each in the layout; past it, a fleet overview and the first FLEET_DETAIL's columns.
COLUMNS_MAX = 8
FLEET_DETAIL = 4
#: Longest time a reading waits before it is sent to rerun (s): each series is one ``send_columns``
#: call per interval. Range: 0 (every :meth:`Dashboard.log` call sends at once) .. 10 s.
FLUSH_S = 1.0
FLUSH_S_RANGE = (0.0, 10.0)
#: Most ``send_columns`` calls a second (one per series and flush): a fleet's flushes spread out
#: beyond it (253 vehicles, ~3,300 series: one every ~3 s) rather than take the ground station's core.
CALLS_PER_S = 1000.0
#: Most of the ground station's time the dashboard's flushes may take; past it they come less often.
DASHBOARD_SHARE = 0.25
#: Longest one flush step may take (s) when :meth:`Dashboard.log` finds a flush due; the rest follows.
FLUSH_BUDGET_S = 0.02


def blueprint(sysids: Iterable[int]) -> rrb.Blueprint:
    """The layout: one column per vehicle (depth, error, planes, attitude, mode, link, events).

    Past :data:`COLUMNS_MAX` vehicles a column each is neither readable nor cheap (rerun logs
    every view of a blueprint: 255 columns are ~2,000 views); the layout is then the whole
    fleet's depth, tracking error and link health in three plots, and the first vehicles'
    columns beside them.
    """
    sysids = sorted(sysids)
    fleet: list[Any] = []
    if len(sysids) > COLUMNS_MAX:
        fleet = [rrb.Vertical(
            rrb.TimeSeriesView(origin="vehicles", contents="+ vehicles/*/depth/vehicle",
                               name=f"fleet of {len(sysids)}: depth (m, down)"),
            rrb.TimeSeriesView(origin="vehicles", contents="+ vehicles/*/error/tracking",
                               name="fleet: tracking error (m)"),
            rrb.TimeSeriesView(origin="vehicles", contents="+ vehicles/*/link/loss_pct",
                               name="fleet: packet loss %"),
            name="fleet")]
        sysids = sysids[:FLEET_DETAIL]
    columns: list[Any] = list(fleet)
    for s in sysids:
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


def _time_columns(t_s: list[float], t_wall: list[float]) -> list[rr.TimeColumn]:
    """Both timelines of a batch of rows (numpy arrays: rerun converts a list element by element)."""
    return [rr.TimeColumn(VEHICLE_TIMELINE, duration=np.asarray(t_s, dtype=np.float64)),
            rr.TimeColumn(WALL_TIMELINE, timestamp=np.asarray(t_wall, dtype=np.float64))]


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
                 recording_id: str | None = None, flush_s: float = FLUSH_S) -> None:
        if not (math.isfinite(flush_s) and FLUSH_S_RANGE[0] <= flush_s <= FLUSH_S_RANGE[1]):
            raise CagetrackError(f"dashboard flush interval {flush_s!r} s is outside "
                                 f"{FLUSH_S_RANGE[0]:g}..{FLUSH_S_RANGE[1]:g} s")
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
        self._known: set[int] = set()
        self.planes_limit_rad: dict[int, float] = {}
        self.flush_s = flush_s
        self._next_flush = time.monotonic() + flush_s
        # (sysid, channel) -> (vehicle times s, wall times s, values): rows gathered until the next flush
        self._columns: dict[tuple[int, str], tuple[list[float], list[float], list[float]]] = {}
        self._events: dict[int, tuple[list[float], list[float], list[str], list[str]]] = {}
        #: rows queued and not yet sent to rerun
        self.pending_rows = 0
        self._layout_stale = False
        #: Flush from :meth:`log` when due; False when the owner's loop calls :meth:`flush` itself
        #: (in slices, between reads of its socket: :meth:`gcs.recordings.recorder.Recorder.tick`).
        self.auto_flush = True
        self._calls = 0  # rerun calls of the flush round under way
        self._round_s = 0.0  # time spent in the flush round under way
        self._styles: list[int] = []  # vehicles whose series styles are still to be sent
        self.rec.send_blueprint(blueprint([]))

    def add_vehicle(self, sysid: int) -> None:
        """Declare a vehicle's series (names, colours, limit lines) and resend the layout, both with the next flush."""
        if sysid in self._known:
            return
        self._known.add(sysid)
        self.sysids.append(sysid)
        self._styles.append(sysid)  # ~20 static logs: sent within the flush budget, not on the frame's path
        self._layout_stale = True  # sent with the next flush: a fleet appearing at once costs one layout

    def _send_styles(self, sysid: int) -> None:
        root = f"vehicles/{sysid}"
        for channel, (path, name, colour) in CHANNEL_PATHS.items():
            style = rr.SeriesLines(colors=[colour], names=[name])
            if channel == "mode":
                style = rr.SeriesLines(colors=[colour], names=[name], interpolation_mode="StepAfter")
            self.rec.log(f"{root}/{path}", style, static=True)
        for path, name in zip(LIMIT_PATHS, ("+0.4 rad limit", "-0.4 rad limit"), strict=True):
            self.rec.log(f"{root}/{path}", rr.SeriesLines(colors=[[230, 60, 60]], names=[name], widths=[1.0]),
                         static=True)

    def log(self, readings: Iterable[Reading], t_wall: float | None = None) -> None:
        """Queue readings (from :meth:`gcs.dashboard.telemetry.Fleet.feed`) for the next :meth:`flush`.

        Nothing is sent to rerun here: each series gathers its rows and goes out as one
        ``send_columns`` call per flush interval (``flush_s``), since rerun's per-call cost
        (~100 us of Python and Arrow work) is what bounded the fleet a ground station takes.
        """
        t_wall = time.time() if t_wall is None else t_wall
        for r in readings:
            sysid = r.sysid
            if sysid not in self._known:
                self.add_vehicle(sysid)
            channel = r.channel
            if channel == "planes_limit_rad":
                self.planes_limit_rad[sysid] = float(r.value)
                continue
            if channel == "event":
                ev = self._events.get(sysid)
                if ev is None:
                    ev = self._events[sysid] = ([], [], [], [])
                ev[0].append(r.t_s)
                ev[1].append(t_wall)
                ev[2].append(str(r.value))
                ev[3].append(r.level)
                self.pending_rows += 1
                continue
            col = self._columns.get((sysid, channel))
            if col is None:
                if channel not in CHANNEL_PATHS:
                    continue
                col = self._columns[(sysid, channel)] = ([], [], [])
            col[0].append(r.t_s)
            col[1].append(t_wall)
            col[2].append(float(r.value))
            self.pending_rows += 1
        if self.flush_s <= 0.0:
            self.flush()
        elif self.auto_flush and time.monotonic() >= self._next_flush:
            self.flush()

    def due_in_s(self) -> float:
        """Seconds until the next flush is due (0 if it is, or if one is under way)."""
        return max(0.0, self._next_flush - time.monotonic())

    def flush(self, budget_s: float = math.inf) -> int:
        """Send queued rows to rerun, one ``send_columns`` per series; the number of rows sent.

        ``budget_s``: stop after about this much time (the series left go first next time),
        so a fleet's flush never holds the receive loop long enough to overflow its socket.
        The next flush is due ``flush_s`` after this one ends, or later for a big fleet:
        at most ``CALLS_PER_S`` rerun calls a second, since each costs ~100 us whatever it holds.
        """
        t0 = time.monotonic()
        while self._styles and time.monotonic() - t0 < budget_s:
            self._send_styles(self._styles.pop(0))
        if self._layout_stale and not self._styles:
            self._layout_stale = False
            self.rec.send_blueprint(blueprint(self.sysids))
        sent = 0
        columns, events = self._columns, self._events
        while columns and time.monotonic() - t0 < budget_s:
            (sysid, channel), (t_s, t_wall, values) = next(iter(columns.items()))
            del columns[(sysid, channel)]
            root = f"vehicles/{sysid}"
            times = _time_columns(t_s, t_wall)
            v = np.asarray(values, dtype=np.float64)
            self.rec.send_columns(f"{root}/{CHANNEL_PATHS[channel][0]}", indexes=times,
                                  columns=rr.Scalars.columns(scalars=v))
            if channel == "planes_rad":  # the limit lines share the planes' rows (and their time columns)
                lim = np.full(v.shape, self.planes_limit_rad.get(sysid, PLANES_LIMIT_DEFAULT_RAD))
                self.rec.send_columns(f"{root}/{LIMIT_PATHS[0]}", indexes=times,
                                      columns=rr.Scalars.columns(scalars=lim))
                self.rec.send_columns(f"{root}/{LIMIT_PATHS[1]}", indexes=times,
                                      columns=rr.Scalars.columns(scalars=-lim))
                self._calls += 2
            self._calls += 1
            sent += v.size
        while events and not columns and time.monotonic() - t0 < budget_s:
            sysid, (t_s, t_wall, texts, levels) = next(iter(events.items()))
            del events[sysid]
            self.rec.send_columns(f"vehicles/{sysid}/events", indexes=_time_columns(t_s, t_wall),
                                  columns=rr.TextLog.columns(text=texts, level=levels))
            self._calls += 1
            sent += len(texts)
        self.pending_rows -= sent
        now = time.monotonic()
        self._round_s += now - t0
        if not columns and not events and not self._styles:
            # this round is done: the next one after the interval, or later if the rounds take more
            # than DASHBOARD_SHARE of the time (a big fleet on a busy machine: fewer, bigger batches)
            self._next_flush = now + max(self.flush_s, self._calls / CALLS_PER_S, self._round_s / DASHBOARD_SHARE)
            self._calls = 0
            self._round_s = 0.0
        return sent

    def close(self) -> None:
        """Flush the recording to disk and stop serving (a viewer that went away loses nothing on disk)."""
        self.flush()
        try:
            self.rec.flush(timeout_sec=10.0)
        except RuntimeError as exc:  # the gRPC peer (spawned viewer) is gone; the FileSink still flushed
            log.warning("dashboard viewer unreachable at close: %s", exc)
        self.rec.disconnect()
