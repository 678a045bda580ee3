"""Run reports: a recorded mission (``.tlog`` or ``.rrd``) as Markdown with PNG plots and metrics.

``cagetrack gcs report RUN.tlog`` reads every frame back (pymavlink), decodes it as the
ground station did live (:class:`gcs.dashboard.telemetry.Fleet`), and writes per vehicle: depth
against the cage (and the tracked target), tracking error, planes with their limits and
pitch as a PNG, and the metrics table: handoff time, time to |e| < 1 cm after the
handoff, RMS and peak error after the handoff and over the last 40 s, saturation share,
packet loss. An ``.rrd`` written by the dashboard is read with rerun's own reader and gives
the same series (packet loss as the dashboard last logged it).

Error: vehicle depth minus the cage depth the vehicle was given (the relayed setpoint, else
the cage sensor), at the vehicle's telemetry instants; the same definition as the
in-process simulation's ``error_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cagetrack.errors import CagetrackError  # noqa: E402
from cagetrack.metrics import TextEvent, TrackingMetrics, at_planes_limit, handoff_time_s, tracking_metrics  # noqa: E402
from cagetrack.params import PLANES_LIMIT_DEFAULT_RAD  # noqa: E402
from gcs.dashboard.telemetry import Fleet, Reading  # noqa: E402

_PNG_META = {"Software": None}  # no matplotlib version in the PNG: regenerated files are identical


@dataclass
class VehicleRun:
    """Every reading of one vehicle in a recording, by channel.

    ``series[channel]`` is a pair of arrays (t_s, value), shape (n,) each, sorted by time.
    """

    sysid: int
    series: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    events: list[tuple[float, str]] = field(default_factory=list)
    loss_pct: float = math.nan
    frames: int = 0
    planes_limit_rad: float = PLANES_LIMIT_DEFAULT_RAD

    def get(self, channel: str) -> tuple[np.ndarray, np.ndarray]:
        """(t_s, value) of a channel; empty arrays if never recorded."""
        return self.series.get(channel, (np.zeros(0), np.zeros(0)))

    @property
    def handoff_s(self) -> float | None:
        """Vehicle time of the handoff event (STATUSTEXT "handoff..."), else of the first cage-tracking mode."""
        handoff = handoff_time_s(TextEvent(t, text) for t, text in self.events)
        if handoff is not None:
            return handoff
        # an operator-flown run has no handoff: its reference is the switch to cage tracking
        for t, text in self.events:
            if text == "mode cage_tracking":
                return t
        return None

    def cage_series(self) -> tuple[np.ndarray, np.ndarray]:
        """The cage depth the vehicle was given: relayed setpoints, else the cage sensor."""
        t, v = self.get("setpoint_m")
        return (t, v) if t.size else self.get("cage_m")

    def error(self) -> tuple[np.ndarray, np.ndarray]:
        """(t_s, depth - cage) at the depth samples that have a cage depth around them."""
        td, d = self.get("depth_m")
        tc, c = self.cage_series()
        if td.size == 0 or tc.size == 0:
            return self.get("error_m")
        keep = (td >= tc[0]) & (td <= tc[-1])
        return td[keep], d[keep] - np.interp(td[keep], tc, c)

    def saturated(self, t: np.ndarray) -> np.ndarray:
        """Whether the planes were at their limit at times ``t`` (the command held from each sample)."""
        tp, p = self.get("planes_rad")
        if tp.size == 0:
            return np.zeros(t.size, dtype=bool)
        idx = np.clip(np.searchsorted(tp, t, side="right") - 1, 0, tp.size - 1)
        return at_planes_limit(p[idx], self.planes_limit_rad)

    def metrics(self) -> TrackingMetrics:
        """Tracking metrics (:func:`cagetrack.metrics.tracking_metrics`) of the run."""
        t, e = self.error()
        if t.size == 0:
            raise CagetrackError(f"vehicle {self.sysid}: no depth and cage samples in the recording")
        return tracking_metrics(t, e, self.saturated(t), self.handoff_s)

    def after_handoff(self) -> tuple[float, float] | None:
        """(RMS, peak) |error| from the handoff to the end (m); None without a handoff."""
        h = self.handoff_s
        t, e = self.error()
        if h is None or t.size == 0 or not np.any(t >= h):
            return None
        tail = e[t >= h]
        return float(np.sqrt(np.mean(tail ** 2))), float(np.max(np.abs(tail)))


def _collect(readings: list[Reading], runs: dict[int, VehicleRun], raw: dict[int, dict[str, list]]) -> None:
    for r in readings:
        run = runs.setdefault(r.sysid, VehicleRun(r.sysid))
        if r.channel == "event":
            run.events.append((r.t_s, str(r.value)))
        elif r.channel == "planes_limit_rad":
            run.planes_limit_rad = float(r.value)
        else:
            raw.setdefault(r.sysid, {}).setdefault(r.channel, []).append((r.t_s, float(r.value)))


def _finish(runs: dict[int, VehicleRun], raw: dict[int, dict[str, list]]) -> dict[int, VehicleRun]:
    for sysid, chans in raw.items():
        for ch, pts in chans.items():
            a = np.array(pts, dtype=float)
            order = np.argsort(a[:, 0], kind="stable")
            runs[sysid].series[ch] = (a[order, 0], a[order, 1])
    return dict(sorted(runs.items()))


def load_tlog(path: Path) -> dict[int, VehicleRun]:
    """Per-vehicle series of a ``.tlog`` (cage-sensor frames go to the vehicle when there is one).

    The frames come from :func:`cagetrack.recording.read_frames`; they are decoded as the
    ground station decoded them live (:class:`gcs.dashboard.telemetry.Fleet`), so the
    report of a ``.tlog`` and of the dashboard's ``.rrd`` have the same channels.
    """
    from cagetrack.recording import heartbeat_vehicles, read_frames

    frames = list(read_frames(Path(path)))
    vehicles = heartbeat_vehicles(frames)
    # The cage sensor does not say whose cage it is; with one vehicle it is that vehicle's.
    # With several, the relayed setpoints (addressed to each vehicle) carry the cage depth.
    cage_owner = vehicles[0] if len(vehicles) == 1 else None
    fleet = Fleet()
    runs: dict[int, VehicleRun] = {}
    raw: dict[int, dict[str, list]] = {}
    for t_wall, msg in frames:
        if msg.get_srcSystem() == 100 and cage_owner is None:
            continue
        _collect(fleet.feed(msg, t_wall, cage_owner if msg.get_srcSystem() == 100 else None), runs, raw)
    for sysid, run in runs.items():
        v = fleet.vehicles.get(sysid)
        if v is not None:
            run.loss_pct, run.frames = v.loss_pct, v.received
    runs = {s: r for s, r in runs.items() if s in vehicles}
    if not runs:
        raise CagetrackError(f"{path}: no vehicle heartbeat in the log: is it a cagetrack ground-station .tlog?")
    return _finish(runs, raw)


def load_rrd(path: Path) -> dict[int, VehicleRun]:
    """Per-vehicle series of a dashboard ``.rrd`` (read with rerun's RrdReader)."""
    from rerun.chunk import RrdReader

    from gcs.dashboard.rerun_dashboard import CHANNEL_PATHS, VEHICLE_TIMELINE

    path = Path(path)
    if not path.is_file():
        raise CagetrackError(f"no recording at {path}: give the path of an .rrd written by the ground station")
    by_path = {p: ch for ch, (p, _n, _c) in CHANNEL_PATHS.items()}
    runs: dict[int, VehicleRun] = {}
    raw: dict[int, dict[str, list]] = {}
    try:
        chunks = list(RrdReader(path).stream())
    except Exception as exc:
        raise CagetrackError(f"{path}: not a readable rerun recording ({exc})") from exc
    for chunk in chunks:
        parts = chunk.entity_path.strip("/").split("/", 2)
        if chunk.is_static or len(parts) < 3 or parts[0] != "vehicles" or not parts[1].isdigit():
            continue
        sysid, sub = int(parts[1]), parts[2]
        batch = chunk.to_record_batch()
        if VEHICLE_TIMELINE not in batch.schema.names:
            continue
        t_s = batch.column(VEHICLE_TIMELINE).cast("int64").to_numpy() / 1e9
        if sub == "events":
            texts = batch.column("TextLog:text").to_pylist()
            out = [Reading(sysid, float(t), "event", (x[0] if isinstance(x, list) else x) or "")
                   for t, x in zip(t_s, texts, strict=True)]
        elif sub in by_path:
            vals = [v[0] if v else math.nan for v in batch.column("Scalars:scalars").to_pylist()]
            out = [Reading(sysid, float(t), by_path[sub], float(v)) for t, v in zip(t_s, vals, strict=True)]
        else:
            continue
        _collect(out, runs, raw)
    runs = _finish(runs, raw)
    for run in runs.values():
        t, v = run.get("loss_pct")
        if v.size:
            run.loss_pct = float(v[-1])
    if not runs:
        raise CagetrackError(f"{path}: no vehicles/<sysid>/ entities: is it a cagetrack dashboard recording?")
    return runs


def load_run(path: Path) -> dict[int, VehicleRun]:
    """A ``.tlog`` or ``.rrd`` recording, per vehicle."""
    path = Path(path)
    if path.suffix == ".rrd":
        return load_rrd(path)
    if path.suffix == ".tlog":
        return load_tlog(path)
    raise CagetrackError(f"{path}: expected a .tlog (telemetry log) or .rrd (dashboard recording)")


def plot_run(run: VehicleRun, path: Path, title: str) -> None:
    """Depth (down) vs cage and target, tracking error, planes (deg) with limits, pitch (deg)."""
    fig, axes = plt.subplots(4, 1, figsize=(8.0, 9.0), sharex=True)
    ax = axes[0]
    tc, c = run.cage_series()
    if tc.size:
        ax.plot(tc, c, "r--", lw=1.2, label="cage (given to the vehicle)")
    tt, tg = run.get("target_m")
    if tt.size:
        ax.plot(tt, tg, ":", color="purple", lw=1.0, label="tracked target")
    td, d = run.get("depth_m")
    ax.plot(td, d, "b-", lw=1.5, label="vehicle depth")
    ax.invert_yaxis()  # depth points down, as in the thesis's figures
    ax.set_ylabel("depth (m)")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title, fontsize=9)
    te, e = run.error()
    axes[1].plot(te, e * 100.0, "g-", lw=1.0)
    axes[1].axhline(1.0, color="0.5", ls=":", lw=0.8)
    axes[1].axhline(-1.0, color="0.5", ls=":", lw=0.8)
    axes[1].set_ylabel("error (cm)")
    tp, p = run.get("planes_rad")
    lim = math.degrees(run.planes_limit_rad)
    axes[2].plot(tp, np.degrees(p), "k-", lw=1.0)
    for s in (lim, -lim):
        axes[2].axhline(s, color="r", ls="--", lw=0.8)
    axes[2].set_ylim(-1.25 * lim, 1.25 * lim)
    axes[2].set_ylabel("planes (deg)")
    tq, q = run.get("pitch_rad")
    axes[3].plot(tq, np.degrees(q), "g-", lw=1.0)
    axes[3].set_ylabel("pitch (deg)")
    axes[3].set_xlabel("vehicle time (s)")
    h = run.handoff_s
    for a in axes:
        a.grid(True, lw=0.3)
        if h is not None:
            a.axvline(h, color="0.6", lw=0.8, ls="-.")
    fig.tight_layout()
    fig.savefig(path, dpi=90, metadata=_PNG_META)
    plt.close(fig)


def metrics_rows(run: VehicleRun) -> list[tuple[str, str]]:
    """(label, value) rows of the report's metrics table."""
    m = run.metrics()
    rows = [("handoff at", "none" if m.handoff_s is None else f"{m.handoff_s:.3f} s"),
            ("|e| < 1 cm after handoff", "never" if m.settle_after_handoff_s is None
             else f"{m.settle_after_handoff_s:.1f} s")]
    ah = run.after_handoff()
    if ah is not None:
        rows += [("RMS error after handoff", f"{ah[0] * 100:.3f} cm"),
                 ("peak error after handoff", f"{ah[1] * 100:.3f} cm")]
    rows += [("RMS error, last 40 s", f"{m.rms_last40_m * 100:.3f} cm"),
             ("peak error, last 40 s", f"{m.peak_last40_m * 100:.3f} cm"),
             ("time saturated", f"{m.saturated_share * 100:.1f} %"),
             ("packet loss (vehicle to ground)", "unknown" if math.isnan(run.loss_pct) else f"{run.loss_pct:.2f} %")]
    return rows


def write_report(recording: Path, out_dir: Path | None = None,
                 runs: dict[int, VehicleRun] | None = None) -> Path:
    """Write ``<stem>-report.md`` and its PNGs (``<stem>-vehicle<sysid>.png``); returns the Markdown path.

    ``runs``: the recording already read by :func:`load_run` (it is read here otherwise).
    """
    recording = Path(recording)
    runs = load_run(recording) if runs is None else runs
    out_dir = Path(out_dir) if out_dir is not None else recording.parent
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = recording.stem
    md = [f"# Run report: {recording.name}", "",
          f"{len(runs)} vehicle(s): {', '.join(str(s) for s in runs)}. Error = vehicle depth - cage depth given "
          "to the vehicle; |e| < 1 cm counts from the handoff.", ""]
    for sysid, run in runs.items():
        png = out_dir / f"{stem}-vehicle{sysid}.png"
        plot_run(run, png, f"{recording.name}: vehicle {sysid}")
        md += [f"## Vehicle {sysid}", "", "| metric | value |", "| --- | ---: |"]
        try:
            md += [f"| {a.replace('|', chr(92) + '|')} | {b} |" for a, b in metrics_rows(run)]
        except CagetrackError as exc:
            md += [f"| metrics | not available: {exc} |"]
        md += ["", f"![vehicle {sysid}]({png.name})", "", "Events:", ""]
        md += [f"- {t:8.3f} s  {text}" for t, text in run.events] or ["- none"]
        md.append("")
    path = out_dir / f"{stem}-report.md"
    path.write_text("\n".join(md))
    return path
