"""In-process simulation: the plant and the vehicle agent's core in one loop.

The loop is the lockstep protocol without the sockets: at each step the sim measures the
plant, the cage sensor's reading is relayed as the setpoint stamped for that step (through
the scenario's [link] latency and loss, :class:`cagetrack.setpoint_link.SetpointDelay`, as
the sim bridge's cage link does), the agent answers a planes command, and the plant
advances one step with it held.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cagetrack import trace
from cagetrack.events import Event
from cagetrack.scenario import Scenario, load_scenario
from cagetrack.setpoint_link import SetpointDelay
from cagetrack.trace import TRACE_COLUMNS as TRACE_COLUMNS  # the one column list, re-exported
from cagetrack.vehicle import load_coefficients
from sim_bridge.plant import LinearPlant
from sim_bridge.sensors import SensorModel
from vehicle_agent.cage_target import CageSetpoint
from vehicle_agent.context import SensorSample
from vehicle_agent.step import StepRunner

#: What the in-process loop does not know: it has no link whose latency it could time, and it
#: applies no [[faults]] (the sim bridge does).
UNKNOWN = frozenset({"sp_to_planes_s", "faults"})
#: The columns run_scenario fills, in the order of its rows (pitch_rad = x[2], pitch_rate_rad_s = x[1], heave = x[0]).
_ROW_COLUMNS = ("t_s", "depth_m", "command_m", "cage_m", "planes_rad", "error_m", "pitch_rad", "pitch_rate_rad_s",
                "heave_m_s", "depth_rate_m_s", "xcom1", "xcom2", "meas_depth_m", "meas_pitch_rad",
                "meas_pitch_rate_rad_s", "meas_depth_rate_m_s", "saturated", "mode")


@dataclass(eq=False, kw_only=True)
class Trace(trace.Trace):
    """The in-process run's :class:`cagetrack.trace.Trace`, with the scenario it ran.

    Every column is known but ``sp_to_planes_s``; ``late`` is all False (the loop waits for
    every step), ``events`` are the vehicle's.
    """

    scenario: Scenario


def run_scenario(scenario: Scenario | str | Path) -> Trace:
    """Run a scenario in process and return its trace."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    plant = LinearPlant(load_coefficients(sc.truth), sc.dt_s, sc.initial_depth_m, sc.planes_lag_tau,
                        sc.heave_force_bias_N, sc.pitch_moment_bias_Nm)
    sensors = SensorModel(sc.noise, sc.seed)
    setpoints: SetpointDelay[CageSetpoint] = SetpointDelay(sc.setpoint_latency_s, sc.setpoint_loss, sc.link_seed)
    vehicle = StepRunner.for_scenario(sc, start_reason=f"scenario {sc.name} start")
    n = sc.steps
    events: list[Event] = []
    # each step's values in a list, written to the columns at the end (one array store per column, not per value)
    rows: list[tuple[object, ...]] = []
    for k in range(n):
        t = k * sc.dt_s
        r = sensors.read(plant)
        cage_m = sc.cage.depth_m(t)
        setpoints.offer(t, CageSetpoint(cage_m, sc.cage.rate_m_s(t), t))
        due = setpoints.due(t)  # one a step at most ([link] latency is constant): the newest
        stepped = vehicle.step(SensorSample(t, r.depth_m, r.pitch_rad, r.pitch_rate_rad_s, r.depth_rate_m_s),
                               due[-1] if due else None)
        res = stepped.result
        events.extend(res.events)
        out = res.output
        # the test signal is the vehicle's: added to its command, clipped to its planes limit
        planes = stepped.planes_rad
        x = plant.x
        depth_m = plant.depth_m
        rows.append((t, depth_m, out.command_m if out.command_m is not None else np.nan, cage_m, planes,
                     depth_m - cage_m, x[2], x[1], x[0], plant.depth_rate_m_s,
                     out.xcom1 if out.xcom1 is not None else 0.0, out.xcom2 if out.xcom2 is not None else 0.0,
                     r.depth_m, r.pitch_rad, r.pitch_rate_rad_s, r.depth_rate_m_s, res.output.saturated,
                     res.mode.label))
        plant.step(planes)
    cols = trace.allocate_columns(n, UNKNOWN)
    if rows:
        for name, values in zip(_ROW_COLUMNS, zip(*rows, strict=True), strict=True):
            cols[name][:] = values
    return Trace(scenario=sc, events=events, unknown=UNKNOWN, **cols)  # type: ignore[arg-type]
