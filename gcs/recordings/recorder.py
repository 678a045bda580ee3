"""What the ground station keeps of a run: the ``.tlog``, the dashboard and its ``.rrd``.

The recorder is transport-agnostic: the ground station hands it every frame it receives
or sends (the parsed pymavlink message; its raw bytes are the frame), and the recorder
writes the frame to the ``.tlog``, decodes it (:class:`gcs.dashboard.telemetry.Fleet`) and logs the
readings to the dashboard. Both files share a stem (``<prefix>-YYYYmmdd-HHMMSS[-N]``), so a
restarted ground station starts a new pair and never overwrites the old one.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from gcs.dashboard.rerun_dashboard import FLUSH_BUDGET_S, Dashboard
from gcs.dashboard.rerun_dashboard import FLUSH_S as DASHBOARD_FLUSH_S
from gcs.dashboard.telemetry import Fleet
from gcs.recordings.tlog import TlogWriter, new_tlog_path

_NOT_RECORDED = frozenset(("BAD_DATA", "UNKNOWN", "SETUP_SIGNING"))  # SETUP_SIGNING's bytes are the key


class Recorder:
    """The ``.tlog``, the per-vehicle state and (optionally) the dashboard of one ground-station run.

    Parameters
    ----------
    out_dir : Path
        Where the ``.tlog`` and ``.rrd`` go.
    prefix : str
        File-name prefix.
    view : {"record", "serve", "spawn"} or None
        Dashboard view (see :mod:`gcs.dashboard.rerun_dashboard`); None: no dashboard, only the ``.tlog``.
    dashboard_flush_s : float
        Longest time (s) a reading waits before the dashboard sends it (one ``send_columns``
        per series and interval; :data:`gcs.dashboard.rerun_dashboard.FLUSH_S`).
    log_frames : bool
        Write frames to the ``.tlog`` here; False when the links write it themselves
        (``cagetrack.link.Link.tlog = recorder.tlog``).
    """

    def __init__(self, out_dir: Path = Path("runs"), prefix: str = "gcs", view: str | None = "record",
                 grpc_port: int = 9876, web_port: int = 9090, log_frames: bool = True,
                 rrd_path: Path | None = None, dashboard_flush_s: float = DASHBOARD_FLUSH_S) -> None:
        self.tlog: TlogWriter | None = TlogWriter(directory=Path(out_dir), prefix=prefix) if log_frames else None
        self.fleet = Fleet()
        self.dashboard: Dashboard | None = None
        if view is not None:
            if rrd_path is None:
                rrd_path = self.tlog.path.with_suffix(".rrd") if self.tlog else \
                    new_tlog_path(Path(out_dir), prefix, ".rrd")
            try:
                self.dashboard = Dashboard(Path(rrd_path), view, grpc_port, web_port, flush_s=dashboard_flush_s)
            except Exception:
                if self.tlog is not None:
                    self.tlog.close()
                    if self.tlog.records == 0:
                        self.tlog.path.unlink()  # a start that failed leaves no empty recording behind
                raise

    @property
    def rrd_path(self) -> Path | None:
        """The dashboard's recording, if any."""
        return self.dashboard.rrd_path if self.dashboard else None

    def frame(self, msg: Any, vehicle: int | None = None, t_wall: float | None = None) -> None:
        """A frame received or sent: to the ``.tlog`` (unless the links log), the fleet state, the dashboard.

        ``vehicle`` attributes a cage-sensor frame to the vehicle whose cage it is.
        """
        t_wall = time.time() if t_wall is None else t_wall
        if msg.get_type() in _NOT_RECORDED:
            return
        if self.tlog is not None:
            self.tlog.write_frame(msg.get_msgbuf(), int(t_wall * 1e6))
        readings = self.fleet.feed(msg, t_wall, vehicle)
        if self.dashboard is not None and readings:
            self.dashboard.log(readings, t_wall)

    def tick(self) -> float:
        """Send the dashboard's queued rows if their flush is due; seconds until the next one is (inf: none)."""
        if self.dashboard is None:
            return float("inf")
        self.dashboard.auto_flush = False  # from now on this loop flushes, in slices
        if self.dashboard.due_in_s() <= 0.0:
            self.dashboard.flush(budget_s=FLUSH_BUDGET_S)
        return self.dashboard.due_in_s()

    def close(self) -> None:
        """Flush and close both files."""
        if self.tlog is not None:
            self.tlog.close()
        if self.dashboard is not None:
            self.dashboard.close()


def relay_cage(link: Any) -> Any:
    """A fleet ground station's relay over ``link`` (a :class:`gcs.operator.fleet_link.ZenohFleetLink`).

    Returns ``relay(msg, vehicle)``: a cage sensor's frame for ``vehicle`` goes out as that
    vehicle's setpoint (:class:`gcs.station.relay.CageRelay`, one per vehicle, as ``gcs run``
    relays for its one vehicle); ``relay(None, None)`` sends the 1 Hz ground heartbeat (and a
    TIMESYNC, for the link latency) to every vehicle heard, as ``gcs run`` does.
    """
    import logging

    from cagetrack import messages as mm
    from cagetrack.node import Every
    from cagetrack.ratelimit import KindLimiter, more_since
    from gcs.station.relay import CageRelay

    log = logging.getLogger("gcs")
    limiter = KindLimiter(1.0, burst=5)  # a stranger's flood on the cage keys: a line a second, not one a frame

    def warn(why: str) -> None:
        if (before := limiter.allow("cage", time.monotonic())) is not None:
            log.warning("%s%s", why, more_since(before))

    relays: dict[int, CageRelay] = {}
    beat = Every(1.0)

    def relay(msg: Any, vehicle: int | None) -> None:
        if msg is None or vehicle is None:
            if beat.due():
                hb = mm.heartbeat_other(mm.mav.MAV_TYPE_GCS)
                for sysid in sorted(set(link.addr) - {mm.CAGE_SYSID}):
                    link.send(hb, sysid)
                    link.send(mm.mav.MAVLink_timesync_message(0, time.time_ns()), sysid)
            return
        r = relays.get(vehicle)
        if r is None:
            def send(m: Any, sysid: int = vehicle) -> None:
                link.send(m, sysid, heard_only=False)  # over Zenoh a vehicle's key is known before it speaks

            r = relays[vehicle] = CageRelay(vehicle, send, warn)
        r.feed(msg)

    return relay
