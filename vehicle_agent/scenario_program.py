"""What a scenario asks of the vehicle's own software, step by step.

A scenario (``cagetrack.scenario``, the shared format) describes the plant, the cage and the
sensors, which the simulator owns, and also a test programme that runs on the vehicle: the depth-hold target
(a fixed depth, the cage's depth, or a schedule of depth changes) and an identification test
signal added to the planes command. This class is that programme. The vehicle's step
(:class:`vehicle_agent.step.StepRunner`), taken by the in-process simulation and by the agent
process alike, calls it, so a scenario flies the same in process and over three processes.

The programme runs while the vehicle is in the scenario's mode. Once it has been in it and
leaves it (an operator's mode change, a failsafe), the programme ends for good: no more
hold targets, no test signal (a vehicle told to surface must not keep dithering its planes).

No I/O; the caller passes the time, the mode and the cage depth it has.
"""

from __future__ import annotations

from cagetrack.modes import Mode
from cagetrack.scenario import Scenario, planes_dither
from vehicle_agent.core import VehicleCore


class ScenarioProgram:
    """Hold-depth targets and the planes test signal of one scenario.

    Parameters
    ----------
    scenario : Scenario
    core : VehicleCore
        The vehicle it runs on: its planes limit (design coefficients) clips the command
        plus the test signal; its depth limits must hold every scheduled depth.

    Raises
    ------
    OutOfRangeError
        A scheduled depth (or the initial hold depth) outside the vehicle's depth limits.
    """

    def __init__(self, scenario: Scenario, core: VehicleCore) -> None:
        self.sc = scenario
        self.planes_limit_rad = float(core.ctx.coeffs.planes_limit_rad)
        self.dither = planes_dither(scenario)  # shape (steps,) or None
        self.started = False
        self.ended: str | None = None  # why the programme stopped, once it has
        # refused before the run, not half-way through it
        for t_s, depth_m in scenario.depth_schedule:
            core.ctx.check_depth(depth_m, f"scenario {scenario.name}: depth_schedule at {t_s:g} s:")
        if scenario.mode is Mode.DEPTH_HOLD and not scenario.follow_cage and not scenario.depth_schedule:
            core.ctx.check_depth(scenario.cage.mean_m, f"scenario {scenario.name}: hold depth (cage mean)")

    def _on(self, mode: Mode) -> bool:
        """Whether the programme acts in ``mode`` (and note its start and end)."""
        if self.ended is not None:
            return False
        if mode is self.sc.mode:
            self.started = True
            return True
        if self.started:
            self.ended = f"the vehicle left {self.sc.mode.label} for {mode.label}"
        return False

    def before_control(self, core: VehicleCore, t_s: float, cage_m: float | None, starting: bool) -> None:
        """Set the hold-depth target for the step at ``t_s`` (before the mode runs).

        ``starting``: the scenario's mode is about to be entered (the first step), so a
        depth-hold scenario gets its initial target (the cage's depth, the schedule's, or
        the cage's mean depth). Later steps follow the cage or the schedule.
        ``cage_m``: the cage depth the vehicle has for this step (None: none yet).
        """
        sc = self.sc
        if not starting and not self._on(core.mode):
            return
        if starting and sc.mode is not Mode.DEPTH_HOLD:
            return  # another mode takes its targets from elsewhere; later steps follow below
        scheduled = sc.scheduled_depth_m(t_s)
        if sc.follow_cage:
            if cage_m is not None:
                core.set_hold_depth(cage_m)
        elif scheduled is not None:
            core.set_hold_depth(scheduled)
        elif starting:
            core.set_hold_depth(sc.cage.mean_m)

    def planes_rad(self, t_s: float, command_rad: float, mode: Mode) -> float:
        """The planes the vehicle commands at ``t_s`` in ``mode``: the controller's plus the test signal, clipped.

        Outside the scenario's duration or mode (or without a test signal) the command is unchanged.
        """
        if not self._on(mode) or self.dither is None:
            return command_rad
        k = int(round(t_s / self.sc.dt_s))
        if not 0 <= k < self.dither.size:
            return command_rad
        limit = self.planes_limit_rad
        return max(-limit, min(limit, command_rad + float(self.dither[k])))
