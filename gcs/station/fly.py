"""The ground station flying a mission and judging it from what it recorded.

``cagetrack gcs fly SCENARIO --link ... --out DIR`` runs the ground station (the same
:class:`gcs.station.node.GcsNode` as ``cagetrack gcs run``: cage relay, heartbeats, recording)
until the vehicle's telemetry reaches the scenario's last step, then judges the mission by
the scenario's ``[expect]`` criteria (:func:`gcs.station.judge.judge`) on the ground
station's *own recording*: every ``flight-NN.tlog`` in ``DIR``. It is the mission runner of
the containerized missions (``docker/compose.yaml``).

- Nothing recorded is lost across a restart: each start records to a new
  ``flight-NN.tlog`` (and ``events-NN.jsonl``), never over an older one; the judgement
  merges all of them by vehicle time (a step seen twice counts once).
- The error judged is what a ship sees: the vehicle's reported depth (LOCAL_POSITION_NED of
  the vehicle) minus the cage sensor's depth (LOCAL_POSITION_NED of the cage system) at the
  same time stamp; saturation from the reported planes (NAMED_VALUE_FLOAT ``PLANES``); the
  hand-off time from the vehicle's ``handoff`` STATUSTEXT, stamped with the vehicle time of
  the telemetry before it.
- Exit codes: 0 the mission met its criteria, 1 it failed them, 2 bad input (scenario,
  criteria), 3 no mission to judge (no vehicle within the start-up time, vehicle lost,
  time limit, stopped by a signal before the end).
"""

from __future__ import annotations

import csv
import logging
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cagetrack import messages as mm
from cagetrack.errors import CagetrackError
from cagetrack.metrics import TextEvent, TrackingMetrics, at_planes_limit, handoff_time_s, tracking_metrics
from cagetrack.modes import Mode
from cagetrack.node import StopFlag
from cagetrack.recording import read_tlogs
from cagetrack.scenario import Scenario, load_scenario

log = logging.getLogger("gcs")

TLOG_PATTERN = re.compile(r"^flight-(\d+)\.tlog$")
TRACE_COLUMNS = ("t_s", "depth_m", "cage_m", "error_m", "planes_rad", "saturated", "source")


def next_recording(out_dir: Path) -> int:
    """The number of the next ``flight-NN.tlog`` in ``out_dir`` (1 for an empty folder)."""
    used = [int(m.group(1)) for p in out_dir.glob("flight-*.tlog") if (m := TLOG_PATTERN.match(p.name))]
    return max(used, default=0) + 1


def recordings(out_dir: Path) -> list[Path]:
    """Every ``flight-NN.tlog`` in ``out_dir``, oldest first."""
    found = [(int(m.group(1)), p) for p in out_dir.glob("flight-*.tlog") if (m := TLOG_PATTERN.match(p.name))]
    return [p for _, p in sorted(found)]


@dataclass
class Ev:
    """An event of the recording (the attributes write_results reads)."""

    t_s: float
    kind: str
    text: str


@dataclass
class TlogTrace:
    """The mission as the ground station recorded it, one row per vehicle step it saw.

    The judge's view of the recorded vehicle (:class:`cagetrack.recording.VehicleSeries`,
    built by :func:`read_recordings`). Arrays have shape (n,), sorted by vehicle time
    ``t_s``; ``source[k]`` is the index of the recording (in :attr:`files`) the step came from.
    """

    scenario: Scenario
    files: list[Path]
    t_s: np.ndarray
    depth_m: np.ndarray
    cage_m: np.ndarray
    error_m: np.ndarray
    planes_rad: np.ndarray
    saturated: np.ndarray
    source: np.ndarray
    events: list[Ev] = field(default_factory=list)
    heartbeats: list[int] = field(default_factory=list)  # vehicle heartbeats per recording
    frames: list[int] = field(default_factory=list)  # frames per recording

    @property
    def handoff_s(self) -> float | None:
        """Time of the first hand-off event, if any."""
        return handoff_time_s(self.events)

    def metrics(self) -> TrackingMetrics:
        """Tracking metrics over the steps recorded (a gap in the recording is a gap here)."""
        return tracking_metrics(self.t_s, self.error_m, self.saturated, self.handoff_s)

    def gaps(self, min_s: float = 1.0) -> list[tuple[float, float]]:
        """Spans of vehicle time longer than ``min_s`` with no step recorded, as (from, to)."""
        d = np.diff(self.t_s)
        return [(float(self.t_s[i]), float(self.t_s[i + 1])) for i in np.nonzero(d > min_s)[0]]

    def write_csv(self, path: str | Path) -> None:
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(TRACE_COLUMNS)
            for k in range(self.t_s.size):
                w.writerow([f"{self.t_s[k]:.3f}", repr(float(self.depth_m[k])), repr(float(self.cage_m[k])),
                            repr(float(self.error_m[k])), repr(float(self.planes_rad[k])),
                            int(self.saturated[k]), int(self.source[k])])


def read_recordings(files: list[Path], scenario: Scenario, vehicle: int = mm.VEHICLE_SYSID) -> TlogTrace:
    """Merge the ground station's ``.tlog`` files into one :class:`TlogTrace`.

    Read by :func:`cagetrack.recording.read_tlogs` (a step recorded twice counts once); the
    steps are the vehicle time stamps with the vehicle's depth, the cage sensor's depth and
    the planes all recorded.

    Raises
    ------
    CagetrackError
        No file, or a file that pymavlink cannot read.
    """
    if not files:
        raise CagetrackError("no .tlog recording to judge the mission from")
    series = read_tlogs(files).vehicle(vehicle)
    steps = series.steps("depth_m", "cage_depth_m", "planes_rad")
    d, c, p = series.depth_m[steps], series.cage_depth_m[steps], series.planes_rad[steps]
    events = [Ev(e.t_s, TextEvent(e.t_s, e.text).kind, e.text) for e in series.events]
    return TlogTrace(scenario, list(files), series.t_s[steps], d, c, d - c, p,
                     at_planes_limit(p, scenario.planes_limit_rad),
                     series.source[steps], events, list(series.heartbeats), list(series.frames))


def fly(transport: str, scenario: Scenario, out_dir: Path, sysid: int = mm.VEHICLE_SYSID,
        overrides: dict[str, str] | None = None, timeout_s: float = 600.0, startup_timeout_s: float = 120.0,
        peer_timeout_s: float = 10.0, ready_file: Path | None = None) -> tuple[int, Path]:
    """Run the ground station until the vehicle's telemetry reaches the scenario's last step.

    Returns ``(code, tlog)``: 0 when the end was seen, 3 otherwise (no vehicle within
    ``startup_timeout_s``, vehicle silent ``peer_timeout_s``, ``timeout_s`` reached, or a
    signal), and the recording this run wrote.
    """
    from cagetrack.link import Inbox, open_links
    from gcs.recordings.tlog import TlogWriter
    from gcs.station.node import LINK_PRIORITY, GcsNode, peer_filters

    out_dir.mkdir(parents=True, exist_ok=True)
    n = next_recording(out_dir)
    tlog = out_dir / f"flight-{n:02d}.tlog"
    events = out_dir / f"events-{n:02d}.jsonl"
    last_t_s = (scenario.steps - 1) * scenario.dt_s
    stop = StopFlag()
    stop.install()
    inbox = Inbox(LINK_PRIORITY)
    ids = (mm.GCS_SYSID, mm.GCS_COMPID)
    # the recorder's writer: flushed and fsynced every 0.25 s (a killed station keeps its
    # record up to then, which the restart check relies on), never over an existing file
    fh = TlogWriter(tlog)
    try:
        links = open_links("gcs", transport, inbox, {"ground": ids, "cage": ids}, sysid, overrides,
                           peer_filters(sysid))
    except BaseException:
        fh.close()
        raise
    for link in links.values():
        link.tlog = fh
    log.info("recording to %s; flying %s until vehicle time %.3f s", tlog, scenario.name, last_t_s)
    if ready_file is not None:
        ready_file.write_text(f"{tlog}\n")
    node = GcsNode(links, inbox, sysid, out=None, events_path=events, peer_timeout_s=peer_timeout_s)
    outcome = {"code": 3}
    done = threading.Event()

    def watch() -> None:
        start = time.monotonic()
        while not done.wait(0.1):
            now = time.monotonic()
            if node.telemetry_frames and node.t_s >= last_t_s - 1e-6:
                time.sleep(0.5)  # the last step's events and frames still in flight
                outcome["code"] = 0
                stop.set("mission complete")
            elif node.last_vehicle_wall is None and now - start > startup_timeout_s:
                log.error("no vehicle heartbeat within %.0f s", startup_timeout_s)
                stop.set("no vehicle")
            elif now - start > timeout_s:
                log.error("time limit %.0f s reached at vehicle time %.3f s", timeout_s, node.t_s)
                stop.set("time limit")
            else:
                continue
            return

    watcher = threading.Thread(target=watch, name="mission-watch", daemon=True)
    watcher.start()
    try:
        code = node.run(stop)
    finally:
        done.set()
        watcher.join(2.0)
        for link in links.values():
            link.tlog = None
            link.close()
        fh.close()
        if ready_file is not None:
            ready_file.unlink(missing_ok=True)
    if code == 0 and outcome["code"] != 0:
        log.error("stopped (%s) at vehicle time %.3f s before the mission's end", stop.reason, node.t_s)
        code = 3
    log.info("ground station done (%s): %d setpoints relayed, %d telemetry sets", stop.reason or "vehicle lost",
             node.relayed, node.telemetry_frames)
    return code, tlog


def fly_and_judge(transport: str, scenario_name: str, out_dir: Path, rrd: bool = True,
                  **kw: Any) -> tuple[int, dict[str, Any] | None]:
    """``cagetrack gcs fly``: fly, then judge every recording in ``out_dir``; (exit code, metrics doc)."""
    from gcs.station.judge import judge, parse_expect, write_results

    sc = load_scenario(scenario_name)
    source = str(sc.path or sc.name)
    parse_expect(sc.expect, source)  # nothing to judge: refuse before flying
    code, tlog = fly(transport, sc, out_dir, **kw)
    if code != 0:
        return code, None
    trace = read_recordings(recordings(out_dir), sc)
    if trace.t_s.size == 0:
        raise CagetrackError(f"{tlog}: no vehicle telemetry recorded")
    verdicts = judge(trace.metrics(), sc.expect, source)
    extra = {
        "recordings": [{"file": p.name, "frames": f, "vehicle_heartbeats": h}
                       for p, f, h in zip(trace.files, trace.frames, trace.heartbeats, strict=True)],
        "steps_recorded": int(trace.t_s.size),
        "steps_flown": sc.steps,
        "gaps_s": [[round(a, 3), round(b, 3)] for a, b in trace.gaps()],
    }
    doc = write_results(trace, verdicts, out_dir, rrd=rrd,
                        flown_by=f"three processes over MAVLink ({transport}); judged on the ground "
                                 f"station's recording ({', '.join(p.name for p in trace.files)})",
                        extra=extra)
    return (0 if doc["passed"] else 1), doc


def check_restart(out_dir: Path, scenario_name: str, trace_csv: Path | None = None,
                  min_gap_s: float = 10.0) -> list[str]:
    """What a ground-station restart must leave behind; the failures found (empty: all held).

    - at least two recordings, each readable by pymavlink, each with vehicle heartbeats and
      telemetry (the station picked the vehicle up again after the restart);
    - the later one starts after the earlier one ends, with a gap of at least ``min_gap_s``
      of vehicle time between them (the vehicle flew on while nobody listened);
    - if the sim bridge's trace is given (the vehicle side's truth): every step flown, and
      through the gap the vehicle kept tracking the cage, |depth - cage| < 1 cm.
    """
    from cagetrack.metrics import SETTLE_BAND_M

    sc = load_scenario(scenario_name)
    files = recordings(out_dir)
    if len(files) < 2:
        return [f"expected at least 2 recordings in {out_dir}, found {len(files)}"]
    failures = []
    spans = []
    for path in files:
        try:
            tr = read_recordings([path], sc)
        except CagetrackError as exc:
            failures.append(str(exc))
            continue
        if tr.heartbeats[0] == 0 or tr.t_s.size == 0:
            failures.append(f"{path.name}: {tr.heartbeats[0]} vehicle heartbeats, {tr.t_s.size} telemetry steps")
            continue
        spans.append((float(tr.t_s[0]), float(tr.t_s[-1])))
        log.info("%s: %d frames, vehicle time %.3f .. %.3f s (%d steps), %d vehicle heartbeats", path.name,
                 tr.frames[0], tr.t_s[0], tr.t_s[-1], tr.t_s.size, tr.heartbeats[0])
    for (_, end), (start, _) in zip(spans, spans[1:], strict=False):
        if start - end < min_gap_s:
            failures.append(f"recordings overlap or their gap is short: one ends at {end:.3f} s, "
                            f"the next starts at {start:.3f} s (want a gap >= {min_gap_s:g} s)")
    if trace_csv is not None:
        from gcs.station.demo import read_trace

        if not trace_csv.exists():
            return failures + [f"no sim bridge trace at {trace_csv}"]
        truth = read_trace(trace_csv)
        if truth["t_s"].size != sc.steps:
            failures.append(f"sim bridge trace has {truth['t_s'].size} steps, the mission {sc.steps}")
        for (_, end), (start, _) in zip(spans, spans[1:], strict=False):
            gap = (truth["t_s"] > end) & (truth["t_s"] < start)
            peak = float(np.max(np.abs(truth["error_m"][gap]))) if gap.any() else float("nan")
            log.info("vehicle side, while the ground station was away (%.3f .. %.3f s): %d steps flown, "
                     "peak |depth - cage| %.4f m", end, start, int(gap.sum()), peak)
            if not peak < SETTLE_BAND_M:
                failures.append(f"tracking lost while the ground station was away: peak |e| {peak:.4f} m "
                                f"between {end:.3f} and {start:.3f} s (want < {SETTLE_BAND_M} m)")
    return failures


def check_failsafe(tlogs: list[Path], scenario_name: str, trace_csv: Path, vehicle_log: Path,
                   min_gap_s: float = 3.0, slack_s: float = 1.0) -> list[str]:
    """What a ground-link cut must leave behind when FS_GCS_ENABLE surfaces; the failures found.

    ``tlogs``: the ground station's recordings (oldest first).

    - the ground station's recording has a gap of at least ``min_gap_s`` of vehicle time (the
      cut) and, after it, the vehicle in SURFACE (its heartbeats: the station saw the failsafe
      once the link came back);
    - the vehicle's own log shows SURFACE entered after the cut, within FS_GCS_TIMEOUT +
      ``slack_s`` of the last vehicle step the ground recorded (the vehicle's last ground
      heartbeat was at most one heartbeat period, 1 s, before it: no earlier than
      FS_GCS_TIMEOUT - 1 s - ``slack_s``);
    - the sim bridge's truth: the vehicle rises from then on (true depth 10 s later is
      shallower by at least 0.5 m, or the vehicle is within 0.5 m of the surface).
    """
    from cagetrack.recording import read_csv_log
    from gcs.station.demo import read_trace

    sc = load_scenario(scenario_name)
    timeout = sc.params.get("FS_GCS_TIMEOUT")
    if timeout is None:
        raise CagetrackError(f"{scenario_name}: the scenario must set FS_GCS_TIMEOUT in [params] to be checked")
    if not tlogs:
        return ["no .tlog recording of the ground station"]
    ground = read_tlogs(tlogs).vehicle(mm.VEHICLE_SYSID)
    stamps = ground.t_s[ground.received["depth_m"]]
    gaps = np.nonzero(np.diff(stamps) >= min_gap_s)[0]
    if gaps.size == 0:
        return [f"the ground station's recording has no gap of {min_gap_s:g} s or more: the link was never cut"]
    t_cut, t_back = float(stamps[gaps[0]]), float(stamps[gaps[0] + 1])
    log.info("ground recording: vehicle steps up to %.3f s, then from %.3f s (the cut)", t_cut, t_back)
    failures = []
    after = ground.received["mode"] & (ground.t_s >= t_back)
    if not np.any(ground.mode[after] == Mode.SURFACE.label):
        seen = sorted(set(ground.mode[after].tolist()))
        failures.append(f"after the link came back ({t_back:.3f} s) the ground station never saw the vehicle "
                        f"in surface (modes seen: {seen or 'none'})")
    onboard = read_csv_log(vehicle_log)
    in_surface = (onboard.mode == Mode.SURFACE.label) & (onboard.t_s > t_cut)
    if not in_surface.any():
        return failures + [f"the vehicle's own log never shows surface after the cut at {t_cut:.3f} s"]
    t_fs = float(onboard.t_s[np.argmax(in_surface)])
    delay = t_fs - t_cut
    log.info("vehicle log: surface entered at %.3f s, %.3f s after the last step the ground recorded "
             "(FS_GCS_TIMEOUT %g s)", t_fs, delay, timeout)
    if not timeout - 1.0 - slack_s <= delay <= timeout + slack_s:
        failures.append(f"surface entered {delay:.3f} s after the cut: want FS_GCS_TIMEOUT {timeout:g} s "
                        f"(-1 s heartbeat period) within {slack_s:g} s")
    truth = read_trace(trace_csv)
    t, depth = truth["t_s"], truth["depth_m"]
    k0 = int(np.searchsorted(t, t_fs))
    k1 = int(np.searchsorted(t, t_fs + 10.0))
    if k1 >= t.size:
        return failures + [f"the sim bridge's trace ends at {t[-1]:.3f} s, before surface + 10 s"]
    d0, d1 = float(depth[k0]), float(depth[k1])
    log.info("truth: depth %.3f m at surface entry, %.3f m 10 s later", d0, d1)
    if not (d1 < d0 - 0.5 or d1 < 0.5):
        failures.append(f"the vehicle did not rise: true depth {d0:.3f} m at surface entry, {d1:.3f} m 10 s later")
    return failures
