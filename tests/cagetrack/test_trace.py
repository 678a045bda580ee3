"""The one trace type: one column list for both producers, an exact CSV round trip, a lockstep run's truth."""

from __future__ import annotations

import csv
import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from cagetrack import trace
from cagetrack.app import simulate
from cagetrack.app.simulate import run_scenario
from cagetrack.errors import CagetrackError
from cagetrack.scenario import SCENARIO_DIR, load_scenario
from cagetrack.trace import (
    TRACE_COLUMNS,
    TRUTH_COLUMNS,
    VEHICLE_COLUMNS,
    Trace,
    TraceBuilder,
    TraceFileError,
)
from gcs.station.demo import read_trace
from gcs.station.launch import start_system, transport_string

# `cagetrack sim --out` CSVs had these columns in this order before the traces were one type
IN_PROCESS_COLUMNS = ("t_s", "depth_m", "command_m", "cage_m", "planes_rad", "mode", "error_m",
                      "pitch_rad", "pitch_rate_rad_s", "heave_m_s", "depth_rate_m_s", "saturated",
                      "xcom1", "xcom2", "meas_depth_m", "meas_pitch_rad", "meas_pitch_rate_rad_s",
                      "meas_depth_rate_m_s")
# the sim bridge's CSV before (docker results of older runs hold these)
OLD_SIM_BRIDGE_COLUMNS = ("t_s", "depth_m", "cage_m", "planes_rad", "error_m", "pitch_rad", "pitch_rate_rad_s",
                          "heave_m_s", "depth_rate_m_s", "late", "sp_to_planes_s")


def header(path: Path) -> tuple[str, ...]:
    """The header row of a CSV."""
    with open(path, newline="") as fh:
        return tuple(next(csv.reader(fh)))


def assert_same_columns(a: Trace, b: Trace, columns: tuple[str, ...] = TRACE_COLUMNS) -> None:
    """Every column of ``columns`` equal, bit for bit (NaN where NaN), with the same dtype."""
    for c in columns:
        assert a[c].dtype == b[c].dtype, c
        np.testing.assert_array_equal(a[c], b[c], err_msg=c, strict=True)


@pytest.fixture(scope="module")
def noisy_run() -> simulate.Trace:
    """30 s of the excitation scenario in process: sensor noise, a planes test signal, saturation."""
    sc = load_scenario("ident-excitation")
    assert sc.noise
    return run_scenario(dataclasses.replace(sc, duration_s=30.0))


def sim_bridge_like(n: int = 3) -> Trace:
    """A trace built a step at a time as the sim bridge does, with a late step (no reply: NaN latency)."""
    b = TraceBuilder(unknown=VEHICLE_COLUMNS)
    for k in range(n):
        late = k == 1
        row = {c: 0.1 * k + j / 3 for j, c in enumerate(b.columns)}
        row.update(late=late, sp_to_planes_s=float("nan") if late else 1e-3 * (k + 1) / 7,
                   faults="sensor_bias:depth_m link_cut:hil" if late else "none")
        b.append(**row)
    assert len(b) == n
    return b.build()


def test_the_column_list_is_one_for_the_dataclass_and_both_producers():
    """The Trace fields, the in-process module's list and the sim bridge's builder all use TRACE_COLUMNS, in order."""
    columns = tuple(f.name for f in dataclasses.fields(Trace) if f.name not in ("unknown", "events"))
    assert columns == TRACE_COLUMNS
    assert simulate.TRACE_COLUMNS is TRACE_COLUMNS
    assert tuple(c for c in TRACE_COLUMNS if c not in VEHICLE_COLUMNS) == TraceBuilder(VEHICLE_COLUMNS).columns
    assert set(TRUTH_COLUMNS) <= set(TRACE_COLUMNS) and not set(TRUTH_COLUMNS) & set(VEHICLE_COLUMNS)


def test_in_process_csv_keeps_its_columns_in_order(tmp_path, noisy_run):
    """`cagetrack sim --out` still writes its historical columns first, in their order, the link's after."""
    path = tmp_path / "trace.csv"
    noisy_run.write_csv(path)
    cols = header(path)
    assert cols == TRACE_COLUMNS
    assert cols[:len(IN_PROCESS_COLUMNS)] == IN_PROCESS_COLUMNS


def test_in_process_csv_round_trip_is_exact(tmp_path, noisy_run):
    """Reading back an in-process trace gives every column bit for bit, and writing that again the same text."""
    path = tmp_path / "trace.csv"
    noisy_run.write_csv(path)
    back = Trace.read_csv(path)
    assert back.unknown == noisy_run.unknown == {"sp_to_planes_s", "faults"}
    assert_same_columns(back, noisy_run)
    # the run is not trivial: sensor noise and saturation (a NaN command is test_a_nan_command_is_a_value_not_...;
    # this run holds depth throughout, so its command is never NaN)
    assert np.any(noisy_run.meas_depth_m != noisy_run.depth_m) and noisy_run.saturated.any()
    again = tmp_path / "again.csv"
    back.write_csv(again)
    assert again.read_text() == path.read_text()


def test_step_by_step_trace_round_trip_is_exact(tmp_path):
    """A builder's trace reads back exactly, NaN latency and late flag included, its unknown columns empty cells."""
    tr = sim_bridge_like()
    assert tr.unknown == set(VEHICLE_COLUMNS)
    assert np.isnan(tr.command_m).all() and list(tr.mode) == ["", "", ""] and not tr.saturated.any()
    path = tmp_path / "sim-trace.csv"
    tr.write_csv(path)
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert all(r[c] == "" for r in rows for c in VEHICLE_COLUMNS)
    assert [r["late"] for r in rows] == ["0", "1", "0"] and rows[1]["sp_to_planes_s"] == "nan"
    back = read_trace(path)
    assert back.unknown == tr.unknown
    assert_same_columns(back, tr)
    assert back["late"] is back.late and len(back) == 3


def test_an_older_sim_bridge_csv_reads_with_the_missing_columns_unknown(tmp_path):
    """A sim bridge CSV of the earlier layout (fewer columns, another order) reads by name, the rest unknown."""
    path = tmp_path / "old.csv"
    path.write_text(",".join(OLD_SIM_BRIDGE_COLUMNS) + "\n" + "0.0,1.5,2.0,0.1,-0.5,0.01,0.02,0.03,0.04,0,0.002\n")
    tr = read_trace(path)
    assert tr.unknown == set(TRACE_COLUMNS) - set(OLD_SIM_BRIDGE_COLUMNS)
    assert tr["error_m"][0] == -0.5 and tr["sp_to_planes_s"][0] == 0.002 and not tr.late[0]
    assert np.isnan(tr.meas_depth_m).all()


@pytest.mark.parametrize(("text", "says"), [
    ("t_s,depth_m,source\n0.0,1.0,1\n", "not trace columns"),
    ("t_s,depth_m,depth_m\n0.0,1.0,1.0\n", "each column once"),
    ("depth_m\n1.0\n", "t_s among them"),
    ("t_s,depth_m\n0.0\n", "has 1 cells"),
    ("t_s,depth_m\n0.0,deep\n", "not a number"),
    ("t_s,depth_m\n0.0,inf\n", "must be finite"),
    ("t_s,depth_m\n0.0,nan\n", "must be finite"),
    ("t_s,depth_m\n0.0,1.0\n0.125,\n", "empty in row 3 only"),
    ("t_s,late\n0.0,yes\n", "not 0 or 1"),
    ("", "no header"),
])
def test_read_csv_refuses_what_is_not_a_trace(tmp_path, text, says):
    """A foreign column, a repeated one, no t_s, a short row, a non-number, a non-finite truth, a half-empty column
    or a bad flag is refused, saying which."""
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(TraceFileError, match=says):
        Trace.read_csv(path)


def test_read_csv_refuses_a_missing_file(tmp_path):
    """A trace file that is not there is a TraceFileError (a CagetrackError), naming the file."""
    with pytest.raises(CagetrackError, match="nope.csv"):
        Trace.read_csv(tmp_path / "nope.csv")


def test_a_nan_command_is_a_value_not_an_unknown(tmp_path):
    """NaN in a column where it means "none this step" (command_m) is written nan and read back as known."""
    cols = trace.allocate_columns(2)
    cols["t_s"][:] = [0.0, 0.125]
    cols["command_m"][:] = [np.nan, 3.0]
    cols["mode"][:] = ["depth_hold", "cage_tracking"]
    cols["faults"][:] = ["none", "sensor_nan:depth_m"]
    tr = Trace(**cols)
    tr.write_csv(tmp_path / "t.csv")
    back = Trace.read_csv(tmp_path / "t.csv")
    assert back.unknown == frozenset()
    assert_same_columns(back, tr)


def test_builder_refuses_a_row_without_every_known_column():
    """append() with a known column missing, or with an unknown one, is refused (a typo cannot pass)."""
    b = TraceBuilder(unknown=VEHICLE_COLUMNS)
    row = {c: 0.0 for c in b.columns}
    with pytest.raises(CagetrackError, match="missing"):
        b.append(**{c: v for c, v in row.items() if c != "depth_m"})
    with pytest.raises(CagetrackError, match="mode"):
        b.append(**row, mode="mission")
    with pytest.raises(CagetrackError, match="not among the trace columns"):
        TraceBuilder(unknown=("depht_m",))
    assert len(b) == 0


def test_columns_must_have_one_shape_and_a_known_mode_a_text():
    """A trace whose columns differ in length, or whose known mode is empty at a step, is refused."""
    cols = trace.allocate_columns(3)
    cols["mode"][:] = "mission"
    cols["faults"][:] = "none"
    Trace(**cols)
    cols["depth_m"] = np.zeros(2)
    with pytest.raises(CagetrackError, match="depth_m"):
        Trace(**cols)
    cols = trace.allocate_columns(3)
    cols["faults"][:] = "none"
    with pytest.raises(CagetrackError, match="mode"):
        Trace(**cols)
    assert Trace(**cols, unknown=frozenset({"mode"})).unknown == {"mode"}


def test_metrics_need_the_saturation_flag_or_a_substitute(noisy_run):
    """metrics() of a trace without the controller's flag asks for one; given it, the trace's own figures come."""
    tr = sim_bridge_like()
    with pytest.raises(CagetrackError, match="saturated"):
        tr.metrics()
    m = tr.metrics(saturated=np.zeros(3, dtype=bool), handoff_s=0.1)
    assert m.saturated_share == 0.0 and m.handoff_s == 0.1
    # an in-process trace knows both (its hand-off from its events)
    assert noisy_run.metrics().saturated_share == pytest.approx(float(np.mean(noisy_run.saturated)))


def short_copy(tmp_path: Path, name: str, duration_s: float) -> Path:
    """A bundled scenario file with a shorter duration (nothing else changed)."""
    text, n = re.subn(r"(?m)^duration_s\s*=.*$", f"duration_s = {duration_s!r}",
                      (SCENARIO_DIR / f"{name}.toml").read_text())
    assert n == 1
    path = tmp_path / f"{name}-{int(duration_s)}s.toml"
    path.write_text(text)
    assert load_scenario(path) == dataclasses.replace(load_scenario(name), path=load_scenario(path).path,
                                                      duration_s=duration_s)
    return path


@pytest.mark.timeout(180)
def test_lockstep_sim_bridge_trace_equals_in_process_on_the_truth(tmp_path, systems):
    """Three processes in lockstep: the sim bridge's CSV has the in-process columns, its truth equals the in-process
    run's (t and the cage exactly, the rest to float32 on the wire), and it leaves the vehicle's internals unknown."""
    scenario = short_copy(tmp_path, "ident-excitation", 20.0)
    system = start_system(transport_string("udp"), tmp_path / "flight", str(scenario))
    systems.append(system)
    assert system.wait_sim(120.0) == 0
    assert system.close() == {"gcs": 0, "agent": 0, "sim": 0}
    ref = run_scenario(scenario)
    assert header(system.trace_path) == TRACE_COLUMNS
    tr = read_trace(system.trace_path)
    assert len(tr) == len(ref) == 160
    assert tr.unknown == set(VEHICLE_COLUMNS) and ref.unknown == {"sp_to_planes_s", "faults"}
    assert set(tr.faults) == {"none"}  # a scenario without [[faults]]
    assert_same_columns(tr, ref, ("t_s", "cage_m", "late"))
    # float32 on the wire (planes, sensor readings), fed back through the loop (tests/cagetrack/app/test_ident_flight)
    for c in TRUTH_COLUMNS + ("meas_depth_m", "meas_pitch_rad", "meas_pitch_rate_rad_s", "meas_depth_rate_m_s"):
        np.testing.assert_allclose(tr[c], ref[c], rtol=0, atol=1e-5, err_msg=c)
    assert np.max(np.abs(tr.depth_m - ref.depth_m)) < 1e-6
    # the test signal drives the planes to their limits: the comparison is not of a quiet run
    assert np.ptp(ref.planes_rad) > 0.5
    assert np.all(np.isfinite(tr.sp_to_planes_s)) and not tr.late.any()
