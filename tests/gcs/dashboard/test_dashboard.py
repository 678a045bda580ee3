"""The Rerun dashboard: what a recording holds, read back with rerun's own reader."""

from __future__ import annotations

from collections import Counter

import pytest
from rerun.chunk import RrdReader

from cagetrack.app.simulate import run_scenario
from gcs.dashboard.rerun_dashboard import Dashboard
from gcs.dashboard.telemetry import Fleet
from tests.gcs.trace_frames import trace_frames


def rrd_rows(path) -> Counter:
    """Rows per (non-static) entity path of the recording in an .rrd."""
    rows: Counter = Counter()
    for chunk in RrdReader(path).stream():
        if not chunk.is_static:
            rows[chunk.entity_path] += chunk.num_rows
    return rows


def last_scalar(path, entity: str) -> float:
    """The value of scalar series ``entity`` at its latest ``vehicle_time`` in an .rrd."""
    latest: tuple[int, float] | None = None
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            for t, v in zip(batch.column("vehicle_time").to_pylist(), batch.column("Scalars:scalars").to_pylist(),
                            strict=True):
                if latest is None or t > latest[0]:
                    latest = (t, v[0])
    assert latest is not None, f"no {entity} in {path}"
    return latest[1]


def blueprint_view_origins(path) -> list[set[str]]:
    """For each blueprint stored in an .rrd: the space origins of its views."""
    reader = RrdReader(path)
    out = []
    for bp in reader.blueprints():
        origins: set[str] = set()
        for chunk in reader.stream(store=bp):
            batch = chunk.to_record_batch()
            if chunk.entity_path.startswith("/view/") and "ViewBlueprint:space_origin" in batch.schema.names:
                for cell in batch.column("ViewBlueprint:space_origin").to_pylist():
                    origins.update(cell or [])
        out.append(origins)
    return out


@pytest.fixture(scope="module")
def sea_trial():
    """The sea-trial run in process (1201 steps of 0.125 s)."""
    return run_scenario("sea-trial")


def test_two_vehicle_recording_holds_every_series(tmp_path, sea_trial):
    """Two vehicles' telemetry lands in vehicles/1 and vehicles/2, one row per 8 Hz sample, with the blueprint."""
    rrd = tmp_path / "run.rrd"
    dash = Dashboard(rrd, view="record")
    fleet = Fleet()
    n = sea_trial.t_s.size
    for sysid in (1, 2):
        for _raw, msg in trace_frames(sea_trial, sysid):
            dash.log(fleet.feed(msg, vehicle=sysid if msg.get_srcSystem() == 100 else None))
    dash.close()
    rows = rrd_rows(rrd)
    for s in (1, 2):
        for path in ("depth/vehicle", "depth/cage", "depth/target", "error/tracking", "planes/angle",
                     "planes/limit_hi", "planes/limit_lo", "attitude/pitch", "attitude/pitch_rate"):
            assert rows[f"/vehicles/{s}/{path}"] == n, path
        assert rows[f"/vehicles/{s}/mode"] == len(range(0, n, 8))
        assert rows[f"/vehicles/{s}/link/loss_pct"] == len(range(0, n, 8))
        # every agent event plus the one "mode mission" the ground station adds on the first heartbeat
        assert rows[f"/vehicles/{s}/events"] == len(sea_trial.events) + 1
    # the layout is resent as vehicles appear; the last one has a full column per vehicle
    origins = max(blueprint_view_origins(rrd), key=len)
    for s in (1, 2):
        assert {f"vehicles/{s}/{p}" for p in ("depth", "error", "planes", "attitude", "mode", "link",
                                              "events")} <= origins


def test_lossy_link_shows_in_link_health(tmp_path, sea_trial):
    """Dropping every 10th vehicle frame shows as about 10 % packet loss on the dashboard's link series."""
    fleet = Fleet()
    dash = Dashboard(tmp_path / "lossy.rrd")
    for _raw, msg in trace_frames(sea_trial, 3, drop_every=10):
        dash.log(fleet.feed(msg, vehicle=3 if msg.get_srcSystem() == 100 else None))
    dash.close()
    assert fleet.vehicles[3].loss_pct == pytest.approx(10.0, abs=0.2)
    assert fleet.vehicles[3].cage_frames.loss_pct == 0.0
    # what the recording's link series shows at the end of the run, read back with rerun's reader
    assert last_scalar(tmp_path / "lossy.rrd", "/vehicles/3/link/loss_pct") == pytest.approx(10.0, abs=0.2)


def test_existing_recording_is_never_overwritten(tmp_path):
    """Opening a dashboard on an existing .rrd is refused with a clear message and the file is untouched."""
    rrd = tmp_path / "old.rrd"
    rrd.write_bytes(b"keep me")
    with pytest.raises(ValueError, match="never overwritten"):
        Dashboard(rrd)
    assert rrd.read_bytes() == b"keep me"


def test_unknown_view_is_refused(tmp_path):
    """A view other than record/serve/spawn is refused, naming the three."""
    with pytest.raises(ValueError, match="record, serve, spawn"):
        Dashboard(tmp_path / "x.rrd", view="hologram")
