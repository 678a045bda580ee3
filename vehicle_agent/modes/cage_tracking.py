"""Cage tracking (mode 2 of the thesis): the error-space tracker on the cage target."""

from __future__ import annotations

import numpy as np

from cagetrack.modes import Mode
from vehicle_agent.context import StepOutput, VehicleContext
from vehicle_agent.modes.base import VehicleMode


def start_tracking(ctx: VehicleContext) -> None:
    """Start the compensator: from zero (thesis), or bumpless from the last planes.

    Bumpless only continues a command that was actually applied (a handover from depth hold,
    the mission's hold or manual planes). At a cold start there is no command to continue:
    "continuing" planes = 0 would cancel the feedback and, on the 1 m / 20 s cage of Figure 14,
    drops the loop into an antiphase limit cycle (RMS error 141 cm instead of 23 cm).
    """
    a = ctx.at_sea
    if a is not None and a.law is not None:
        start_product(ctx)
        return
    ctx.es.reset()
    s = ctx.sample
    command = ctx.cage.depth_at(ctx.t_s)
    if ctx.params["ES_BUMPLESS"] and ctx.planes_applied and s is not None and command is not None:
        if abs(s.depth_m - command) <= ctx.es.gate_m:
            ctx.es.initialise_bumpless(ctx.last_planes_rad, s.pitch_rate_rad_s, s.pitch_rad,
                                       s.depth_m, command)


def cage_tracking_step(ctx: VehicleContext) -> StepOutput:
    """Error-space planes command toward the cage target at the sample's time."""
    s = ctx.sample
    assert s is not None
    if ctx.at_sea is not None and ctx.at_sea.law is not None:
        return product_step(ctx)
    command = ctx.cage.depth_at(s.t_s)
    assert command is not None  # the precondition guarantees a setpoint was received
    if ctx.at_sea is None:  # the thesis's path, exactly
        out = ctx.es.update(s.pitch_rate_rad_s, s.pitch_rad, s.depth_m, command)
    else:
        out = ctx.es.update(*ctx.measured(), command)
    if out.gate_changed:
        state = "open" if out.gate_open else "closed"
        ctx.emit("gate", f"compensator gate {state} (|e| = {abs(out.error_m):.2f} m)",
                 "info" if out.gate_open else "notice")
    return StepOutput(planes_rad=out.planes_rad, command_m=command, error_m=out.error_m,
                      ucomp_rad=out.ucomp_rad, ufb_rad=out.ufb_rad, xcom1=float(ctx.es.xcom[0]),
                      xcom2=float(ctx.es.xcom[1]), saturated=out.saturated, gate_open=out.gate_open)


def start_product(ctx: VehicleContext) -> None:
    """Start the product law: the internal model from zero; the feedforward and the reference state
    come from the cage estimator's state, so they start at the cage's estimated phase (HANDOFF_PHASE).

    Without HANDOFF_PHASE the cage estimator starts afresh from the newest reading (the compensator
    knows no phase: the thesis's start from zero, on the product law).
    """
    a = ctx.at_sea
    assert a is not None and a.law is not None
    a.law.reset()
    latest = ctx.cage.latest
    if not a.handoff_phase and a.cest is not None and latest is not None:
        a.restart_cage([(latest.depth_m, latest.stamp_s)], ctx.t_s)
        ctx.wire_cage()


def product_step(ctx: VehicleContext) -> StepOutput:
    """The product law toward the estimated cage (vehicle_agent.controllers.product)."""
    a = ctx.at_sea
    s = ctx.sample
    assert a is not None and a.law is not None and s is not None
    x, b = a.plant_state(s)
    w = a.cage_state(s.t_s)
    if w is None:  # no cage estimate yet: the newest setpoint as the mean, no motion
        latest = ctx.cage.latest
        assert latest is not None
        w = np.zeros(a.law.design.Q.size)
        w[0] = latest.depth_m
    out = a.law.update(x, b, w)
    xi = a.law.xi
    return StepOutput(planes_rad=out.planes_rad, command_m=out.reference_m, error_m=out.error_m,
                      ucomp_rad=out.uim_rad, ufb_rad=out.uff_rad + out.ufb_rad, xcom1=float(xi[0]),
                      xcom2=float(xi[1]) if xi.size > 1 else 0.0, saturated=out.saturated)


class CageTrackingMode(VehicleMode):
    """Track the relayed cage depth with zero steady-state error.

    Preconditions: sensor data; at least one cage setpoint received.
    """

    mode = Mode.CAGE_TRACKING

    def refusal(self, ctx: VehicleContext) -> str | None:
        if (why := super().refusal(ctx)) is not None:
            return why
        if ctx.cage.latest is None:
            return "no cage-depth setpoint received yet"
        return None

    def enter(self, ctx: VehicleContext, previous: VehicleMode | None) -> None:
        start_tracking(ctx)

    def run(self, ctx: VehicleContext) -> StepOutput:
        return cage_tracking_step(ctx)
