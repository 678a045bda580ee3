"""Run reports from a recording: the metrics of the recorded mission, from the .tlog and from the .rrd."""

from __future__ import annotations

import pytest

from cagetrack.app.simulate import run_scenario
from gcs.recordings.recorder import Recorder
from gcs.recordings.runreport import load_run, metrics_rows, write_report
from tests.gcs.trace_frames import trace_frames


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The sea-trial run's frames through a Recorder: (trace, tlog path, rrd path)."""
    trace = run_scenario("sea-trial")
    rec = Recorder(tmp_path_factory.mktemp("run"), "sea")
    for _raw, msg in trace_frames(trace, 1):
        rec.frame(msg)
    rec.close()
    return trace, rec.tlog.path, rec.rrd_path


@pytest.mark.parametrize("which", ["tlog", "rrd"])
def test_metrics_from_a_recording_match_the_run(recorded, which):
    """The metrics read back from the .tlog or .rrd equal the in-process run's (float32 telemetry, 1 mm / 0.1 s)."""
    trace, tlog, rrd = recorded
    run = load_run(tlog if which == "tlog" else rrd)[1]
    got, want = run.metrics(), trace.metrics()
    assert got.handoff_s == pytest.approx(40.0)
    assert got.settle_after_handoff_s == pytest.approx(want.settle_after_handoff_s, abs=0.126)
    assert got.rms_last40_m == pytest.approx(want.rms_last40_m, abs=1e-5)
    assert got.peak_last40_m == pytest.approx(want.peak_last40_m, abs=1e-5)
    assert got.saturated_share == pytest.approx(want.saturated_share, abs=1 / trace.t_s.size)
    assert run.loss_pct == 0.0
    t, _e = run.error()
    assert t.size == trace.t_s.size


def test_report_writes_markdown_table_and_plot(recorded, tmp_path):
    """`write_report` writes the Markdown with the metrics table, the events and a PNG per vehicle."""
    _trace, tlog, _rrd = recorded
    md = write_report(tlog, tmp_path)
    text = md.read_text()
    for label, value in metrics_rows(load_run(tlog)[1]):
        assert value in text and label.replace("|", "\\|") in text
    assert "handoff: depth hold -> cage tracking" in text
    png = tmp_path / f"{tlog.stem}-vehicle1.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_lossy_recording_reports_its_packet_loss(tmp_path):
    """A recording whose link dropped every 20th frame reports about 5 % packet loss."""
    rec = Recorder(tmp_path, "lossy", view=None)
    for _raw, msg in trace_frames(run_scenario("sea-trial"), 1, drop_every=20):
        rec.frame(msg)
    rec.close()
    assert load_run(rec.tlog.path)[1].loss_pct == pytest.approx(5.0, abs=0.1)


def test_bad_recordings_are_refused_clearly(tmp_path):
    """A missing file, a wrong suffix and a log without a vehicle each give a clear CagetrackError."""
    with pytest.raises(ValueError, match="no telemetry log"):
        load_run(tmp_path / "gone.tlog")
    with pytest.raises(ValueError, match="expected a .tlog"):
        load_run(tmp_path / "notes.txt")
    (tmp_path / "empty.tlog").write_bytes(b"")
    with pytest.raises(ValueError, match="no vehicle heartbeat"):
        load_run(tmp_path / "empty.tlog")
    (tmp_path / "junk.rrd").write_bytes(b"not rerun")
    with pytest.raises(ValueError, match="not a readable rerun recording"):
        load_run(tmp_path / "junk.rrd")


def test_report_and_replay_commands(recorded, tmp_path):
    """`gcs report` prints the table and writes the files; `gcs replay` writes a new .rrd; bad paths exit 2."""
    import subprocess
    import sys

    from tests.conftest import REPO
    from tests.gcs.dashboard.test_dashboard import rrd_rows

    trace, tlog, _rrd = recorded
    cli = [sys.executable, "-m", "cagetrack.app", "gcs"]
    res = subprocess.run([*cli, "report", str(tlog), "--out-dir", str(tmp_path)], capture_output=True, text=True,
                         timeout=120, cwd=REPO)
    assert res.returncode == 0, res.stderr
    assert "handoff at" in res.stdout and "40.000 s" in res.stdout
    assert (tmp_path / f"{tlog.stem}-report.md").is_file() and (tmp_path / f"{tlog.stem}-vehicle1.png").is_file()
    out = tmp_path / "replayed.rrd"
    res = subprocess.run([*cli, "replay", str(tlog), "--out", str(out)], capture_output=True, text=True,
                         timeout=120, cwd=REPO)
    assert res.returncode == 0, res.stderr
    assert rrd_rows(out)["/vehicles/1/depth/vehicle"] == trace.t_s.size
    for args in (["report", str(tmp_path / "none.tlog")], ["replay", str(tmp_path / "none.tlog")],
                 ["report", str(tmp_path / "x.csv")]):
        res = subprocess.run([*cli, *args], capture_output=True, text=True, timeout=120, cwd=REPO)
        assert res.returncode == 2 and "error:" in res.stderr, args
