"""Every tunable of the vehicle agent, declared as data (unit, range, default, meaning)."""

from __future__ import annotations

import numpy as np

from cagetrack.params import PLANES_LIMIT_DEFAULT_RAD, ParamRule, ParamSpec, ParamStore
from vehicle_agent.controllers.error_space import POLE_SETS

POLE_SET_NAMES = ("tracking", "damped", "custom")


def _custom_pole_specs() -> list[ParamSpec]:
    specs = []
    for i, pole in enumerate(POLE_SETS["tracking"], start=1):
        specs.append(ParamSpec(f"ES_P{i}_RE", "rad/s", -20.0, -1e-3, float(np.real(pole)),
                               f"custom pole {i}, real part (used when ES_POLE_SET = custom)"))
        specs.append(ParamSpec(f"ES_P{i}_IM", "rad/s", -20.0, 20.0, 0.0,
                               f"custom pole {i}, imaginary part (pairs must be conjugate)"))
    return specs


SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("ES_POLE_SET", "enum", 0, 2, 0, "error-space pole set: tracking, damped or custom",
              integer=True, choices=POLE_SET_NAMES),
    ParamSpec("CAGE_PERIOD_S", "s", 5.0, 120.0, 20.0, "cage period the internal model is designed for"),
    ParamSpec("ES_GATE_M", "m", 0.05, 10.0, 1.0, "compensator held at zero while |depth error| exceeds this"),
    ParamSpec("ES_ANTIWINDUP", "bool", 0, 1, 1, "stop the compensator integrating into saturation",
              integer=True),
    ParamSpec("ES_AW_RATE", "rad/s", 0.05, 5.0, 0.4,
              "anti-windup: rate at which the saturated compensator is pulled back"),
    ParamSpec("ES_BUMPLESS", "bool", 0, 1, 1, "initialise the compensator so handover does not jump",
              integer=True),
    ParamSpec("PLANES_LIM_RAD", "rad", 0.05, 0.6, PLANES_LIMIT_DEFAULT_RAD, "symmetric saturation of the planes"),
    ParamSpec("SMC_GAIN", "-", 0.1, 5.0, 1.2801, "sliding-mode leading gain (C code 1.2801, eq 19 0.4994)"),
    ParamSpec("SMC_ETA", "rad", 0.0, 5.0, 1.0, "sliding-mode switching gain eta"),
    ParamSpec("SMC_PHI", "-", 0.01, 10.0, 0.5, "sliding-mode boundary layer phi"),
    ParamSpec("DEPTH_MIN_M", "m", 0.0, 50.0, 0.0, "shallowest depth accepted as a setpoint"),
    ParamSpec("DEPTH_MAX_M", "m", 1.0, 200.0, 20.0, "deepest depth accepted as a setpoint"),
    ParamSpec("HANDOFF_S", "s", 0.0, 600.0, 40.0, "mission: depth hold time before cage tracking"),
    ParamSpec("MIS_DEPTH_M", "m", 0.0, 200.0, 3.0, "mission: depth-hold target (the cage mean depth)"),
    ParamSpec("HOLD_DEPTH_M", "m", 0.0, 200.0, 3.0, "depth-hold mode target when none is commanded"),
    ParamSpec("SP_STALE_S", "s", 0.2, 30.0, 1.0, "cage setpoint older than this is stale (predicted)"),
    *_custom_pole_specs(),
)

# --- rules between parameters (checked on PARAM_SET, on a scenario's [params], on a file load) ---
# The depth window must be a window. A default target (HOLD_DEPTH_M, MIS_DEPTH_M) set outside it
# is refused at once, as depth hold or the mission would refuse it later; but the window itself
# may always be tightened past a target (an operator closing in the limits in shallow water must
# not be made to move the targets first): that target is then refused where it is used (mode
# entry, mission start) with the limits of that moment.
RULES: tuple[ParamRule, ...] = (
    ParamRule("DEPTH_MIN_M", "DEPTH_MAX_M", strict=True,
              why="an empty depth window refuses every setpoint and every depth hold"),
    *(rule for target, use in (("HOLD_DEPTH_M", "depth hold"), ("MIS_DEPTH_M", "the mission"))
      for rule in (ParamRule("DEPTH_MIN_M", target, when=(target,),
                             why=f"{use} would refuse a target outside the depth limits"),
                   ParamRule(target, "DEPTH_MAX_M", when=(target,),
                             why=f"{use} would refuse a target outside the depth limits"))),
)

# --- what a change rebuilds (VehicleContext.rebuild_controllers); any other parameter is read where it is used ---
#: The error-space design's inputs (pole placement and the internal model: python-control, about a millisecond).
ES_DESIGN_PARAMS = frozenset({"CAGE_PERIOD_S", "ES_POLE_SET",
                              *(f"ES_P{i}_{part}" for i in range(1, 6) for part in ("RE", "IM"))})
#: The error-space controller's own settings (built on the design, which is kept).
ES_CONTROLLER_PARAMS = frozenset({"ES_GATE_M", "ES_ANTIWINDUP", "ES_AW_RATE", "PLANES_LIM_RAD"})
#: The sliding-mode controller's settings.
SMC_PARAMS = frozenset({"SMC_GAIN", "SMC_ETA", "SMC_PHI", "PLANES_LIM_RAD"})
#: The cage target's settings (no controller is rebuilt for them).
CAGE_PARAMS = frozenset({"CAGE_PERIOD_S", "SP_STALE_S"})

#: The thesis's experiment: both improvements off.
THESIS_OVERRIDES = {"ES_ANTIWINDUP": 0, "ES_BUMPLESS": 0}


def default_params(**overrides: float) -> ParamStore:
    """A fresh store with the product defaults, then ``overrides`` (validated)."""
    return ParamStore(SPECS, overrides, RULES)


def poles_from_params(params: ParamStore) -> str | np.ndarray:
    """The pole set the parameters select: a name or five complex poles, shape (5,)."""
    choice = POLE_SET_NAMES[int(params["ES_POLE_SET"])]
    if choice != "custom":
        return choice
    return np.array([complex(params[f"ES_P{i}_RE"], params[f"ES_P{i}_IM"]) for i in range(1, 6)])
