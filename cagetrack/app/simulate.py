"""In-process simulation: the plant and the vehicle agent's core in one loop.

The loop is the lockstep protocol without the sockets: at each step the sim measures the
plant, the cage sensor's reading is relayed as the setpoint stamped for that step, the
agent answers a planes command, and the plant advances one step with it held.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cagetrack.metrics import TrackingMetrics, handoff_time_s, tracking_metrics
from cagetrack.scenario import Scenario, load_scenario
from cagetrack.vehicle import load_coefficients
from sim_bridge.plant import LinearPlant
from sim_bridge.sensors import SensorModel
from vehicle_agent.cage_target import CageSetpoint
from vehicle_agent.context import Event, SensorSample
from vehicle_agent.step import StepRunner

TRACE_COLUMNS = ("t_s", "depth_m", "command_m", "cage_m", "planes_rad", "mode", "error_m",
                 "pitch_rad", "pitch_rate_rad_s", "heave_m_s", "depth_rate_m_s", "saturated",
                 "xcom1", "xcom2", "meas_depth_m", "meas_pitch_rad", "meas_pitch_rate_rad_s",
                 "meas_depth_rate_m_s")


@dataclass
class Trace:
    """Time series of a run, one row per step; ``planes_rad[k]`` is held over step k.

    Every array has shape (n,). ``command_m`` is the depth the active controller aimed at;
    ``error_m`` is the vehicle's depth minus the cage's. ``depth_m`` ... ``depth_rate_m_s``
    are the plant's true states; the ``meas_*`` columns are what the vehicle's sensors read
    (with the scenario's noise), i.e. what an onboard log would hold.
    """

    scenario: Scenario
    t_s: np.ndarray
    depth_m: np.ndarray
    command_m: np.ndarray
    cage_m: np.ndarray
    planes_rad: np.ndarray
    mode: list[str]
    error_m: np.ndarray
    pitch_rad: np.ndarray
    pitch_rate_rad_s: np.ndarray
    heave_m_s: np.ndarray
    depth_rate_m_s: np.ndarray
    saturated: np.ndarray
    xcom1: np.ndarray
    xcom2: np.ndarray
    meas_depth_m: np.ndarray
    meas_pitch_rad: np.ndarray
    meas_pitch_rate_rad_s: np.ndarray
    meas_depth_rate_m_s: np.ndarray
    events: list[Event] = field(default_factory=list)

    @property
    def handoff_s(self) -> float | None:
        """Time of the first hand-off event, if any."""
        return handoff_time_s(self.events)

    def metrics(self) -> TrackingMetrics:
        """Tracking metrics of the run."""
        return tracking_metrics(self.t_s, self.error_m, self.saturated, self.handoff_s)

    def write_csv(self, path: str | Path) -> None:
        """Write the trace with a header row (columns :data:`TRACE_COLUMNS`)."""
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(TRACE_COLUMNS)
            for k in range(self.t_s.size):
                w.writerow([f"{self.t_s[k]:.3f}"] + [
                    self.mode[k] if c == "mode" else
                    int(self.saturated[k]) if c == "saturated" else
                    repr(float(getattr(self, c)[k]))
                    for c in TRACE_COLUMNS[1:]
                ])


def run_scenario(scenario: Scenario | str | Path) -> Trace:
    """Run a scenario in process and return its trace."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    plant = LinearPlant(load_coefficients(sc.truth), sc.dt_s, sc.initial_depth_m, sc.planes_lag_tau)
    sensors = SensorModel(sc.noise, sc.seed)
    vehicle = StepRunner.for_scenario(sc, start_reason=f"scenario {sc.name} start")
    n = sc.steps
    cols = {c: np.zeros(n) for c in TRACE_COLUMNS if c not in ("mode", "saturated")}
    saturated = np.zeros(n, dtype=bool)
    modes: list[str] = []
    events: list[Event] = []
    for k in range(n):
        t = k * sc.dt_s
        r = sensors.read(plant)
        cage_m = sc.cage.depth_m(t)
        stepped = vehicle.step(SensorSample(t, r.depth_m, r.pitch_rad, r.pitch_rate_rad_s, r.depth_rate_m_s),
                               CageSetpoint(cage_m, sc.cage.rate_m_s(t), t))
        res = stepped.result
        events.extend(res.events)
        out = res.output
        # the test signal is the vehicle's: added to its command, clipped to its planes limit
        planes = stepped.planes_rad
        cols["t_s"][k] = t
        cols["depth_m"][k] = plant.depth_m
        cols["command_m"][k] = out.command_m if out.command_m is not None else np.nan
        cols["cage_m"][k] = cage_m
        cols["planes_rad"][k] = planes
        cols["error_m"][k] = plant.depth_m - cage_m
        cols["pitch_rad"][k] = plant.x[2]
        cols["pitch_rate_rad_s"][k] = plant.x[1]
        cols["heave_m_s"][k] = plant.x[0]
        cols["depth_rate_m_s"][k] = plant.depth_rate_m_s
        cols["xcom1"][k] = out.xcom1 if out.xcom1 is not None else 0.0
        cols["xcom2"][k] = out.xcom2 if out.xcom2 is not None else 0.0
        cols["meas_depth_m"][k] = r.depth_m
        cols["meas_pitch_rad"][k] = r.pitch_rad
        cols["meas_pitch_rate_rad_s"][k] = r.pitch_rate_rad_s
        cols["meas_depth_rate_m_s"][k] = r.depth_rate_m_s
        saturated[k] = res.output.saturated
        modes.append(res.mode.label)
        plant.step(planes)
    return Trace(scenario=sc, mode=modes, saturated=saturated, events=events, **cols)
