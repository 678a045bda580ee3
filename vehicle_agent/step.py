"""One control step, taken the same way by the agent process and the in-process simulation.

The order is the vehicle's: the relayed cage setpoint (if one came for this step), the sensor
sample, the scenario's test programme (hold targets), the start mode (entered at the first
step whose preconditions hold), the active mode's control law, and the programme's planes
test signal added to the command. :class:`vehicle_agent.node.AgentNode` wraps it in MAVLink;
``cagetrack.app.simulate`` calls it directly. No I/O.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from cagetrack.errors import ModeChangeRefused
from cagetrack.events import Event
from cagetrack.modes import Mode
from cagetrack.vehicle import load_coefficients
from vehicle_agent.cage_target import CageSetpoint
from vehicle_agent.context import SensorSample
from vehicle_agent.core import StepResult, VehicleCore
from vehicle_agent.params import default_params
from vehicle_agent.scenario_program import ScenarioProgram

if TYPE_CHECKING:
    from cagetrack.scenario import Scenario


def core_for(scenario: Scenario) -> VehicleCore:
    """The vehicle core configured as ``scenario`` asks (design coefficients, parameters)."""
    return VehicleCore(load_coefficients(scenario.design), default_params(**scenario.params))


@dataclass
class Stepped:
    """What one step produced.

    Attributes
    ----------
    planes_rad : float
        Sent to the actuator: the controller's command plus any test signal, clipped.
    result : StepResult
        The core's step (mode, telemetry, events; the programme's refusals and its end are
        events of the step too, kind ``"programme"``, each said once).
    start_refusal : str or None
        Why the start mode could not be entered on the first step (it is retried each step).
    """

    planes_rad: float
    result: StepResult
    start_refusal: str | None = None


class StepRunner:
    """The vehicle's step: setpoint, sense, programme, start mode, control, test signal.

    Parameters
    ----------
    core : VehicleCore
    program : ScenarioProgram, optional
        The scenario's test programme.
    start_mode : Mode, optional
        Entered at the first step whose preconditions hold (retried each step until then).
    start_reason : str
        The reason the mode change gives for it.
    """

    def __init__(self, core: VehicleCore, program: ScenarioProgram | None = None,
                 start_mode: Mode | None = None, start_reason: str = "start mode") -> None:
        self.core = core
        self.program = program
        self.start_mode = start_mode
        self.start_reason = start_reason
        self.steps = 0
        self._program_refusal: str | None = None
        self._program_end_said = False

    @classmethod
    def for_scenario(cls, scenario: Scenario, start_mode: Mode | None = None,
                     start_reason: str = "start mode") -> StepRunner:
        """The core, programme and start mode of ``scenario`` (``start_mode`` overrides its mode)."""
        core = core_for(scenario)
        return cls(core, ScenarioProgram(scenario, core), start_mode or scenario.mode, start_reason)

    def step(self, sample: SensorSample, setpoint: CageSetpoint | None = None) -> Stepped:
        """Take one step on ``sample`` (and the setpoint stamped for it, if any)."""
        core = self.core
        said: list[Event] = []  # the programme's, added to the step's events after control()
        start_refusal: str | None = None
        if setpoint is not None:
            core.push_setpoint(setpoint)
        core.sense(sample)
        if self.program is not None:
            latest = core.ctx.cage.latest
            try:
                self.program.before_control(core, sample.t_s, latest.depth_m if latest is not None else None,
                                            starting=self.start_mode is not None)
            except ValueError as exc:
                # e.g. DEPTH_MAX_M lowered in flight below a scheduled depth: the old target is
                # kept, and said once per reason (not at every step the schedule asks again)
                if str(exc) != self._program_refusal:
                    said.append(Event(sample.t_s, "programme",
                                      f"scenario hold depth refused at t = {sample.t_s:.3f} s, target kept: {exc}",
                                      "warning"))
                self._program_refusal = str(exc)
        if self.start_mode is not None:
            # Entered at the first step whose preconditions hold (in real time the first
            # cage setpoint may come a step after the first sensor data).
            try:
                core.set_mode(self.start_mode, self.start_reason)
                self.start_mode = None
            except ModeChangeRefused as exc:
                core.ctx.events.clear()
                if self.steps == 0:
                    start_refusal = str(exc)
        res = core.control()
        planes = res.planes_rad
        if self.program is not None:
            planes = self.program.planes_rad(sample.t_s, res.planes_rad, res.mode)
            if self.program.ended is not None and not self._program_end_said:
                self._program_end_said = True
                said.append(Event(sample.t_s, "programme",
                                  f"scenario programme ended ({self.program.ended}): no more scenario hold "
                                  "targets or planes test signal"))
        res.events.extend(said)
        self.steps += 1
        return Stepped(planes, res, start_refusal)
