"""Identification from the ground station's own .tlog of the excitation run flown by three processes.

The three real processes (sim bridge, vehicle agent, gcs) fly shortened copies of
``cagetrack/data/scenarios/ident-excitation.toml`` in lockstep over loopback UDP; `cagetrack ident` then
reads the gcs's ``flight.tlog``. The in-process ``run_scenario`` of the same scenario
(same seed, so the same sensor noise) is the reference.

Tolerances. Everything that crosses the wire is float32 (relative rounding 2**-24 = 6e-8;
at 11 m depth one float32 step is 9.5e-7 m), and the roundings feed back through the
closed loop, so the flown states differ from the in-process ones by up to ~1e-6 (the
lockstep tests allow 1e-6 m in depth, 1e-5 rad in planes). An estimate moves with the data
by at most ``sigma * |delta| / sigma_noise`` (``delta`` the data's change over all n
samples, ``sigma_noise`` >= 0.02 the smallest Appendix A noise): with ``|delta|`` <=
sqrt(4800) * 1e-6 that is 3.5e-3 sigma. The noisy run's estimates must therefore agree to
1e-2 of their one-sigma errors; noise-free, where the fit is exact, to 1e-5 relative (measured:
4e-5 sigma and 5e-8 relative).
"""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cagetrack import ident
from cagetrack.app.simulate import Trace, run_scenario
from cagetrack.scenario import SCENARIO_DIR, load_scenario
from cagetrack.vehicle import load_coefficients
from gcs.station.demo import read_trace
from gcs.station.launch import start_system, transport_string
from tests.conftest import TlogTail, wait_until

ARIES = load_coefficients("aries")
WINDOW = (10.0, None)  # as docs/ident.md: skip the first approach to the schedule


def excitation_copy(tmp_path: Path, duration_s: float, noise: bool) -> Path:
    """The bundled excitation scenario with another duration (and optionally no sensor noise)."""
    text = (SCENARIO_DIR / "ident-excitation.toml").read_text()
    text, n = re.subn(r"(?m)^duration_s\s*=.*$", f"duration_s = {duration_s!r}", text)
    assert n == 1
    if not noise:
        bundled = load_scenario("ident-excitation")
        text, n = re.subn(r"(?ms)^\[sensors\].*?(?=^\[|\Z)", f"[sensors]\nseed = {bundled.seed}\n\n", text)
        assert n == 1
    path = tmp_path / f"ident-{int(duration_s)}s{'' if noise else '-clean'}.toml"
    path.write_text(text)
    # nothing but the duration (and the noise) differs from the bundled run
    bundled = load_scenario("ident-excitation")
    got = load_scenario(path)
    assert got == dataclasses.replace(bundled, path=got.path, duration_s=duration_s,
                                      noise=bundled.noise if noise else {})
    return path


def fly(tmp_path: Path, scenario: Path, systems: list) -> Path:
    """Fly the scenario through the three processes in lockstep; the gcs's .tlog."""
    system = start_system(transport_string("udp"), tmp_path / "flight", str(scenario))
    systems.append(system)
    assert system.wait_sim(150.0) == 0
    codes = system.close()
    assert codes == {"gcs": 0, "agent": 0, "sim": 0}
    return system.tlog_path


def in_process_log(tr: Trace) -> ident.RunLog:
    """The in-process run's sensor readings and planes commands (what an onboard log holds)."""
    return ident.RunLog(tr.t_s, tr.meas_depth_m, tr.meas_pitch_rad, tr.meas_pitch_rate_rad_s,
                        tr.meas_depth_rate_m_s, tr.planes_rad, source="in process")


def check_flight_equals_in_process(tlog: Path, ref: Trace) -> ident.RunLog:
    """The sim's trace and the gcs's .tlog hold the in-process run, step for step, to float32."""
    tr = read_trace(tlog.parent / "trace.csv")
    np.testing.assert_array_equal(tr["t_s"], ref.t_s)
    assert np.max(np.abs(tr["depth_m"] - ref.depth_m)) < 1e-6
    assert np.max(np.abs(tr["planes_rad"] - ref.planes_rad)) < 1e-5
    log = ident.read_tlog(tlog)
    # every step once, none missing, none twice, on the in-process time stamps
    np.testing.assert_array_equal(log.t_s, ref.t_s)
    np.testing.assert_allclose(log.depth_m, ref.meas_depth_m, rtol=0, atol=2e-6)
    np.testing.assert_allclose(log.pitch_rad, ref.meas_pitch_rad, rtol=0, atol=1e-6)
    np.testing.assert_allclose(log.pitch_rate_rad_s, ref.meas_pitch_rate_rad_s, rtol=0, atol=1e-6)
    # depth rate in float32 too (0.01 m/s steps would not pass)
    np.testing.assert_allclose(log.depth_rate_m_s, ref.meas_depth_rate_m_s, rtol=0, atol=1e-6)
    # the planes as commanded: the controller's plus the test signal, clipped, aligned with the sensors
    np.testing.assert_allclose(log.planes_rad, ref.planes_rad, rtol=0, atol=1e-5)
    assert np.max(np.abs(log.planes_rad)) == pytest.approx(ARIES.planes_limit_rad, abs=1e-6)
    return log


def fly_and_identify(tmp_path: Path, duration_s: float, noise: bool, systems: list
                     ) -> tuple[Path, Trace, ident.Identification, ident.Identification]:
    """Fly an excitation copy, check it against in-process, identify both: (tlog, ref, flown, in-process)."""
    scenario = excitation_copy(tmp_path, duration_s, noise=noise)
    tlog = fly(tmp_path, scenario, systems)
    ref = run_scenario(scenario)
    log = check_flight_equals_in_process(tlog, ref)
    return (tlog, ref, ident.identify(log, ARIES, window_s=WINDOW),
            ident.identify(in_process_log(ref), ARIES, window_s=WINDOW))


def cli_ident(tlog: Path, out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "cagetrack.app", "ident", str(tlog), "--window", "10:",
                           "--out", str(out)], capture_output=True, text=True, timeout=120,
                          env={"COLUMNS": "200", "PATH": "/usr/bin:/bin"})


@pytest.mark.timeout(600)  # a guard against a hang: identification is CPU-bound on a shared machine
def test_noisy_excitation_flight_tlog_identifies_as_the_in_process_run(tmp_path, systems):
    """10 min with noise, three processes: .tlog and vehicle-log estimates equal in-process's to 0.01 sigma."""
    tlog, ref, flown, inproc = fly_and_identify(tmp_path, 600.0, True, systems)
    assert flown.output_error is not None and inproc.output_error is not None
    a, b, sigma = flown.estimates(), inproc.estimates(), inproc.output_error.std_error
    for k in ident.ESTIMATED:
        assert abs(a[k] - b[k]) <= 1e-2 * sigma[k], (k, a[k], b[k], sigma[k])
    # the vehicle's own log holds the same steps (sensors as received, planes as sent)
    onboard = ident.read_run_log(tlog.parent / "vehicle.csv")
    assert onboard.measured
    np.testing.assert_array_equal(onboard.t_s, ref.t_s)
    for name in ("depth_m", "pitch_rad", "pitch_rate_rad_s", "depth_rate_m_s"):
        np.testing.assert_allclose(getattr(onboard, name), getattr(ref, f"meas_{name}"), rtol=0, atol=2e-6)
    # the agent computes from float32 sensor values, so its planes differ from in-process in the 7th digit
    np.testing.assert_allclose(onboard.planes_rad, ref.planes_rad, rtol=0, atol=1e-5)
    from_vehicle = ident.identify(onboard, ARIES, window_s=WINDOW).estimates()
    for k in ident.ESTIMATED:
        assert abs(from_vehicle[k] - b[k]) <= 1e-2 * sigma[k], (k, from_vehicle[k], b[k], sigma[k])
    # and the CLI, as an operator runs it on the recording, writes those coefficients
    out = tmp_path / "identified.toml"
    done = cli_ident(tlog, out)
    assert done.returncode == 0, done.stderr
    written = load_coefficients(out)
    for k in ident.ESTIMATED:
        assert getattr(written, k) == pytest.approx(a[k], rel=1e-12), k
    assert written.Mdpl == ARIES.Mdpl and written.Zdpl == ARIES.Zdpl and written.Mtheta == ARIES.Mtheta


@pytest.mark.timeout(600)  # a guard against a hang: identification is CPU-bound on a shared machine
def test_noise_free_excitation_flight_tlog_identifies_aries_to_1_percent(tmp_path, systems):
    """4 min without sensor noise over three processes: Zw, Zq, Mw, Mq from the .tlog within 1 % of ARIES."""
    tlog, _, flown_id, inproc_id = fly_and_identify(tmp_path, 240.0, False, systems)
    flown, inproc = flown_id.estimates(), inproc_id.estimates()
    out = tmp_path / "identified.toml"
    done = cli_ident(tlog, out)
    assert done.returncode == 0, done.stderr
    written = load_coefficients(out)
    for k in ident.ESTIMATED:
        truth = getattr(ARIES, k)
        assert flown[k] == pytest.approx(truth, rel=0.01), k
        assert getattr(written, k) == pytest.approx(truth, rel=0.01), k
        assert flown[k] == pytest.approx(inproc[k], rel=1e-5), k


@pytest.mark.timeout(600)  # a guard against a hang: identification is CPU-bound on a shared machine
def test_operator_surfacing_mid_excitation_ends_the_test_signal(tmp_path, systems):
    """`mode surface` mid-excitation: the agent says once that the programme ended, and surfaces without the signal."""
    scenario = excitation_copy(tmp_path, 600.0, noise=False)
    system = start_system(transport_string("udp"), tmp_path / "flight", str(scenario))
    systems.append(system)
    wait_until(lambda: any(e["event"] == "mode" for e in system.events()), 60.0, "the vehicle's first mode event")
    # mid-excitation on the vehicle's own clock: 10 s (ten test-signal levels) flown, as the gcs logged it
    TlogTail(system.tlog_path).wait_vehicle_time(10.0, 120.0)
    system.send("mode surface")
    assert system.wait_sim(150.0) == 0
    wait_until(lambda: any("scenario programme ended" in e.get("text", "") for e in system.events()), 60.0,
               "the agent's 'scenario programme ended' in the gcs's events")
    assert system.close() == {"gcs": 0, "agent": 0, "sim": 0}
    ended = [e for e in system.events() if "scenario programme ended" in e.get("text", "")]
    assert len(ended) == 1
    assert "left depth_hold for surface" in ended[0]["text"]
    tr = read_trace(system.trace_path)
    before, after = tr["t_s"] < ended[0]["t_s"], tr["t_s"] > ended[0]["t_s"] + 1.0
    jumps = np.abs(np.diff(tr["planes_rad"]))
    # the test signal flips by 0.6 rad (clipped: at least 0.5) between steps; the controller alone does not
    assert jumps[before[1:]].max() > 0.5 and jumps[after[1:]].max() < 0.5
    assert tr["depth_m"][-1] < 0.5  # surfaced
