"""One control step, taken the same way by the agent process and the in-process simulation.

The order is the vehicle's: the relayed cage setpoint (if one came for this step), the sensor
sample judged by the failsafes (:mod:`vehicle_agent.failsafe`: untrusted sensors -> SURFACE with
a blind ascent, depth beyond the limit -> SURFACE), the scenario's test programme (hold
targets), the start mode (entered at the first step whose preconditions hold), the setpoint-loss
failsafe, the active mode's control law, and the programme's planes test signal added to the
command. :class:`vehicle_agent.node.AgentNode` wraps it in MAVLink;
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
from vehicle_agent.core import StepResult, VehicleCore
from vehicle_agent.failsafe import (
    Action,
    DepthLimitRule,
    Reading,
    SensorMonitor,
    SetpointLossRule,
    plan_blind_ascent,
    substitute,
)
from vehicle_agent.params import CONTROLLER_PRESETS, default_params
from vehicle_agent.scenario_program import ScenarioProgram

if TYPE_CHECKING:
    from cagetrack.scenario import Scenario


def core_for(scenario: Scenario) -> VehicleCore:
    """The vehicle core configured as ``scenario`` asks (design coefficients, its controller's preset, then its
    parameters)."""
    params = {**CONTROLLER_PRESETS[scenario.controller], **scenario.params}
    return VehicleCore(load_coefficients(scenario.design), default_params(**params))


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
        self.monitor = SensorMonitor(core.ctx.coeffs)
        self.depth_limit = DepthLimitRule()
        self.setpoint_loss = SetpointLossRule()
        self.last_planes_rad = 0.0  # sent at the previous step (what moved the vehicle since)

    @classmethod
    def for_scenario(cls, scenario: Scenario, start_mode: Mode | None = None,
                     start_reason: str = "start mode") -> StepRunner:
        """The core, programme and start mode of ``scenario`` (``start_mode`` overrides its mode)."""
        core = core_for(scenario)
        return cls(core, ScenarioProgram(scenario, core), start_mode or scenario.mode, start_reason)

    # --- failsafes ------------------------------------------------------------------------

    def apply(self, action: Action) -> None:
        """Act on a failsafe: its event (kind ``"failsafe"``) and its mode; SURFACE if that mode is refused."""
        core, ctx = self.core, self.core.ctx
        ctx.emit("failsafe", action.text, action.severity)
        if action.mode is None:
            return
        try:
            if action.mode is Mode.DEPTH_HOLD:
                if not ctx.sensors_trusted or ctx.sample is None:
                    raise ModeChangeRefused("sensors not trusted")
                depth = action.hold_depth_m if action.hold_depth_m is not None else ctx.sample.depth_m
                ctx.hold_depth_m = min(max(depth, ctx.params["DEPTH_MIN_M"]), ctx.params["DEPTH_MAX_M"])
            core.set_mode(action.mode, f"failsafe {action.rule}")
        except ModeChangeRefused:
            core.set_mode(Mode.SURFACE, f"failsafe {action.rule}: {action.mode.label} refused")

    def start_blind(self, t_s: float) -> None:
        """Plan the blind ascent from the last trusted state, starting at ``t_s``."""
        ctx, p, last = self.core.ctx, self.core.ctx.params, self.monitor.last
        limit = min(p["PLANES_LIM_RAD"], ctx.coeffs.planes_limit_rad)
        if last is None:  # never a trusted depth: assume the surface (where a vehicle starts), planes neutral
            depth, pitch, rate = 0.0, 0.0, 0.0
        else:
            depth, pitch, rate = last.depth_m, last.pitch_rad, last.pitch_rate_rad_s
        ctx.blind = plan_blind_ascent(ctx.coeffs, t_s, depth, pitch, rate, p["FS_BLIND_UP_RAD"], limit,
                                      p["FS_BLIND_MAX_S"])

    def sensors_lost(self, t_s: float, why: str, rule: str = "sensor") -> None:
        """The sensors cannot be trusted from ``t_s``: blind ascent, SURFACE (an event saying why)."""
        ctx = self.core.ctx
        self.monitor.untrust(why)
        ctx.sensors_trusted = False
        self.start_blind(t_s)
        self.apply(self._lost(rule, why))

    def _lost(self, rule: str, why: str) -> Action:
        b = self.core.ctx.blind
        assert b is not None
        return Action(rule, f"failsafe: sensors not trusted ({why}): SURFACE, blind ascent, planes "
                      f"{b.planes_rad:+.2f} rad for {b.up_s:.1f} s from {b.from_depth_m:.2f} m, then neutral",
                      "critical", Mode.SURFACE)

    def _judge(self, sample: Reading) -> None:
        """The sample failsafes: sensor trust, then (on a trusted depth) the depth limit."""
        core, ctx = self.core, self.core.ctx
        p = ctx.params
        trusted, change = self.monitor.check(sample, self.last_planes_rad, p)
        if change == "lost":
            self.start_blind(sample.t_s)
        elif change == "back":
            ctx.blind = None
        core.sense(substitute(sample, trusted, self.monitor.last, ctx.blind, self.monitor.holding))
        ctx.sensors_trusted = trusted
        if change == "lost":
            self.apply(self._lost("sensor", str(self.monitor.fault)))
        elif change == "back":
            self.apply(Action("sensor", f"failsafe cleared: sensors trusted again after {int(p['FS_GOOD_N'])} good "
                              f"steps; the {core.mode.label} controller takes over", "notice"))
        if trusted and not self.monitor.holding:
            assert ctx.sample is not None
            if (a := self.depth_limit.check(ctx.sample.depth_m, p)) is not None:
                self.apply(a)

    def _setpoint_rule(self) -> None:
        core, ctx = self.core, self.core.ctx
        mode = core.mode
        tracking = mode is Mode.CAGE_TRACKING or (mode is Mode.MISSION and core.modes.mission.tracking)
        latest = ctx.cage.latest
        age = ctx.t_s - latest.stamp_s if latest is not None else None
        def mean() -> float | None:  # the cage's mean, within the depth limits; fitted only when the rule fires
            m = ctx.cage.mean_depth_m()
            return None if m is None else min(max(m, ctx.params["DEPTH_MIN_M"]), ctx.params["DEPTH_MAX_M"])

        if (a := self.setpoint_loss.check(tracking, mode, age, mean, ctx.params["SP_STALE_S"], ctx.params)) is not None:
            self.apply(a)

    def step(self, sample: Reading, setpoint: CageSetpoint | None = None) -> Stepped:
        """Take one step on ``sample`` (and the setpoint stamped for it, if any).

        ``sample`` may carry NaN or absurd values (a faulty sensor): the failsafes judge it and
        the step is still taken, on dead-reckoned values, with the failsafe's planes.
        """
        core = self.core
        said: list[Event] = []  # the programme's, added to the step's events after control()
        start_refusal: str | None = None
        if setpoint is not None:
            core.push_setpoint(setpoint)
        self._judge(sample)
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
        self._setpoint_rule()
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
        self.last_planes_rad = planes
        return Stepped(planes, res, start_refusal)
