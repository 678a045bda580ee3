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
    cols = trace.allocate_columns(n, UNKNOWN)
    modes = cols["mode"]
    saturated = cols["saturated"]
    events: list[Event] = []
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
        modes[k] = res.mode.label
        plant.step(planes)
    return Trace(scenario=sc, events=events, unknown=UNKNOWN, **cols)  # type: ignore[arg-type]
