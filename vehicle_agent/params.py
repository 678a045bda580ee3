"""Every tunable of the vehicle agent, declared as data (unit, range, default, meaning)."""

from __future__ import annotations

import numpy as np

from cagetrack.params import PLANES_LIMIT_DEFAULT_RAD, ParamRule, ParamSpec, ParamStore
from vehicle_agent.controllers.error_space import POLE_SETS

POLE_SET_NAMES = ("tracking", "damped", "custom")
#: FS_GCS_ENABLE's choices, in order (vehicle_agent.failsafe.GcsAction).
GCS_ACTIONS = ("continue", "depth_hold", "surface")


def _custom_pole_specs() -> list[ParamSpec]:
    specs = []
    for i, pole in enumerate(POLE_SETS["tracking"], start=1):
        specs.append(ParamSpec(f"ES_P{i}_RE", "rad/s", -20.0, -1e-3, float(np.real(pole)),
                               f"custom pole {i}, real part (used when ES_POLE_SET = custom)"))
        specs.append(ParamSpec(f"ES_P{i}_IM", "rad/s", -20.0, 20.0, 0.0,
                               f"custom pole {i}, imaginary part (pairs must be conjugate)"))
    return specs


#: The failsafes (vehicle_agent.failsafe; the table in docs/safety.md). Wall-clock times are marked "wall".
FAILSAFE_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("FS_GCS_ENABLE", "enum", 0, 2, 2, "ground heartbeat lost: continue (warn only), depth_hold or surface",
              integer=True, choices=GCS_ACTIONS),
    ParamSpec("FS_GCS_TIMEOUT", "s", 1.0, 120.0, 5.0,
              "wall: no ground heartbeat this long (once one was heard) fires FS_GCS_ENABLE"),
    ParamSpec("FS_GCS_NEVER_S", "s", 0.0, 3600.0, 0.0,
              "wall: no ground heartbeat ever, this long after the first sensor step, fires FS_GCS_ENABLE "
              "(0: warn only)"),
    ParamSpec("FS_SP_PREDICT_S", "s", 1.0, 600.0, 20.0,
              "tracking without a cage setpoint: predict this long, then depth hold at the cage's mean"),
    ParamSpec("FS_SP_HOLD_S", "s", 0.0, 3600.0, 60.0,
              "then hold the cage's mean depth this long before surfacing (0: surface at once)"),
    ParamSpec("FS_DRATE_MAX", "m/s", 0.5, 50.0, 3.0,
              "a depth change faster than this since the last trusted depth is a sensor fault"),
    ParamSpec("FS_FROZEN_S", "s", 0.5, 60.0, 2.0,
              "depth bit-identical this long while it must have moved FS_FROZEN_M is a frozen sensor"),
    ParamSpec("FS_FROZEN_M", "m", 0.01, 10.0, 0.1,
              "motion (measured depth rate or the design model) that a frozen depth must contradict"),
    ParamSpec("FS_GOOD_N", "-", 1, 100, 8, "good sensor steps in a row before an untrusted depth is trusted again",
              integer=True),
    ParamSpec("FS_DEPTH_MARGIN", "m", 0.0, 50.0, 2.0, "depth beyond DEPTH_MAX_M plus this -> SURFACE"),
    ParamSpec("FS_SENS_TIMEOUT", "s", 0.5, 30.0, 2.0,
              "wall, real time: no sensor step this long -> blind SURFACE; a value missing this long is a fault"),
    ParamSpec("FS_BLIND_UP_RAD", "rad", 0.01, 0.6, 0.1, "blind ascent: planes angle up (the sign that rises)"),
    ParamSpec("FS_BLIND_MAX_S", "s", 1.0, 600.0, 120.0, "blind ascent: longest time the planes stay up"),
    ParamSpec("FS_TIME_JUMP_S", "s", 0.25, 60.0, 2.0,
              "a sensor stamp more than this past the last accepted one (either way) is refused"),
    ParamSpec("FS_TIME_REBASE_N", "-", 2, 50, 4,
              "refused stamps in a row that agree on a new timeline re-base the vehicle's time", integer=True),
)

#: The mode-2 tracking laws (TRK_LAW's choices, in order).
TRACKING_LAWS = ("thesis", "product")

#: The at-sea capabilities (issue 13; docs/at-sea.md): each one a parameter, all on in the product defaults,
#: all off in the thesis's controller (:data:`CONTROLLER_PRESETS`).
AT_SEA_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("TRK_LAW", "enum", 0, 1, 1, "cage-tracking law: the thesis's error-space tracker on the measured "
              "depth, or the product's (estimates, cage feedforward, internal model of the identified cage)",
              integer=True, choices=TRACKING_LAWS),
    ParamSpec("EST_ENABLE", "bool", 0, 1, 1, "Kalman state estimator: the controllers use its estimates "
              "(heave rate estimated, not measured)", integer=True),
    ParamSpec("EST_BIAS", "bool", 0, 1, 1, "estimate the buoyancy/trim bias and cancel it (no depth offset)",
              integer=True),
    ParamSpec("CAGE_ID", "bool", 0, 1, 1, "identify the cage's period online (8 to 60 s) and follow it "
              "(else CAGE_PERIOD_S)", integer=True),
    ParamSpec("CAGE_NFREQ", "-", 1, 4, 1, "frequencies of the cage's internal model (the identified spectrum's "
              "strongest peaks; measured on JONSWAP seas, 2 or 3 follow the sea no better than 1 and switch "
              "more often)", integer=True),
    ParamSpec("FF_BANK", "bool", 0, 1, 0, "product law: the feedforward follows the cage estimated on a bank of "
              "FF_BANK_N frequencies over the identified peak's band (the internal model keeps the peak); off by "
              "default: it helps a JONSWAP cage designed at Tp (16..23 % of heave std, against 25..30 %) but the "
              "Monte Carlo over sea-states.toml measured worse with it (66 % of missions within 10 cm, against 71 %); "
              "while PRV_ENABLE previews the predicted cage, the preview takes precedence",
              integer=True),
    ParamSpec("FF_BANK_N", "-", 1, 15, 5, "frequencies of the feedforward bank (evenly from 0.8 to 2 times the "
              "identified peak's)", integer=True),
    ParamSpec("PRV_ENABLE", "bool", 0, 1, 1, "product law: predict the cage PRV_HORIZON_S ahead with an "
              "autoregressive model fitted online to the relayed cage readings, and preview the prediction "
              "(preview LQ on the law's own DARE) instead of the Francis feedforward on the identified peak",
              integer=True),
    ParamSpec("LAT_COMP", "bool", 0, 1, 1, "predict the cage from time-stamped setpoints to the instant the "
              "planes act (else the newest setpoint, as the thesis)", integer=True),
    ParamSpec("HANDOFF_PHASE", "bool", 0, 1, 1, "start cage tracking from the cage's estimated phase "
              "(else the compensator from zero)", integer=True),
)

#: The product law's tunables (vehicle_agent.controllers.product; LQR weights by Bryson's rule).
PRODUCT_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("PRD_DEPTH_M", "m", 0.005, 5.0, 0.02, "product law: depth excursion the LQR weighs as acceptable "
              "(smaller: faster, more noise on the planes)"),
    ParamSpec("PRD_PITCH_RAD", "rad", 0.01, 5.0, 0.2, "product law: pitch excursion the LQR weighs as acceptable"),
    ParamSpec("PRD_PLANES_RAD", "rad", 0.01, 5.0, 0.2, "product law: planes excursion from the feedforward the "
              "LQR weighs as acceptable"),
    ParamSpec("PRD_IM_M_S", "m s", 0.01, 100.0, 0.3, "product law: internal-model state the LQR weighs as "
              "acceptable (smaller: the residual of a truth off the design removed faster)"),
    ParamSpec("PRD_IM_CLIP_M", "m", 0.001, 10.0, 0.03, "product law: the internal model integrates the depth "
              "error clipped to this (a transient's large error does not load it)"),
    ParamSpec("PRD_FB_CLIP_M", "m", 0.005, 10.0, 0.1, "product law: the state feedback sees the depth's distance "
              "from its reference clipped to this (a bounded approach from far, no saturated limit cycle)"),
    ParamSpec("PRD_FF_MAX", "-", 0.1, 1.0, 0.97, "product law: the cage's motion is followed in full while its "
              "feedforward needs at most this share of the planes limit; beyond, the reference is scaled down to fit"),
    ParamSpec("PRD_STF_DEPTH_M", "m", 0.005, 5.0, 0.005, "product law on a long-period, low-demand cage "
              "(PRD_STF_MIN_T_S, PRD_STF_DEMAND): the depth excursion weighed as acceptable instead of PRD_DEPTH_M "
              "(measured: JONSWAP Tp 20..25 s, Hs 0.5..1 m 0.4..0.7 mm RMS, 1.4..4.6 mm with PRD_DEPTH_M)"),
    ParamSpec("PRD_STF_MIN_T_S", "s", 8.0, 120.0, 18.0, "the stiff weight PRD_STF_DEPTH_M is used when the "
              "identified peak period is at least this (shorter: the planes' authority binds; measured, the stiff "
              "weight saturates a Tp 15 s, Hs 0.5 m sea)"),
    ParamSpec("PRD_STF_DEMAND", "-", 0.0, 2.0, 0.35, "... and twice the cage record's standard deviation (Hs / 2) "
              "is at most this share of the planes' authority bound at the identified peak period (the tracking "
              "envelope's cages, at the bound, keep PRD_DEPTH_M; measured, JONSWAP Tp 20 s, Hs 1 m saturates "
              "with the stiff weight at 0.42..0.46 of its bound, Tp 25 s, Hs 1 m is tracked at 0.22..0.29); "
              "0 never stiff"),
    ParamSpec("PRD_MIN_AMP_M", "m", 0.0, 1.0, 0.02, "identified cage frequencies with a smaller amplitude are "
              "dropped from the internal model"),
    ParamSpec("PRV_HORIZON_S", "s", 0.125, 10.0, 5.0, "cage preview: how far ahead the law looks at the predicted "
              "cage (its preview gains are about 5 % of the first at 3 s and gone by 5 s; measured, 3 s made the "
              "sea-trial handoff 18.6 s instead of 8.3 s)"),
    ParamSpec("PRV_AR_ORDER", "-", 4, 60, 60, "cage preview: order of the autoregressive predictor (samples 0.25 s "
              "apart it looks back: 60, 15 s, about one peak period of the longest sea)", integer=True),
    ParamSpec("PRV_AR_WINDOW_S", "s", 60.0, 600.0, 180.0, "cage preview: the record the autoregressive model is "
              "fitted on (refitted every 2 s)"),
    ParamSpec("FF_BANK_Q", "m^2/s", 1e-7, 1.0, 3e-4, "feedforward bank: random-walk intensity of each oscillator"),
    ParamSpec("CEST_SD_M", "m", 0.001, 1.0, 0.005, "cage estimator: standard deviation of a relayed cage reading"),
)

#: Who may send what (docs/protocol.md, "Who may send what"): the ground station's identity and the sensor
#: driver's. SYSID_MYGCS is ArduPilot's name and default; the component is any (0) by default because MAVProxy and
#: mavutil send as component 0, the bundled ground station and Mission Planner as 190.
SENDER_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("SYSID_MYGCS", "-", 1, 255, 255,
              "system id of the ground station: commands, setpoints, parameters and missions only from it",
              integer=True),
    ParamSpec("SYSID_MYGCS_COMP", "-", 0, 255, 0,
              "component id of that ground station (0: any component of SYSID_MYGCS; 190: the bundled station)",
              integer=True),
    ParamSpec("HIL_COMPID", "-", 1, 255, 220,
              "component id of this vehicle's system whose HIL frames are the sensors (the sim bridge: 220)",
              integer=True),
    ParamSpec("SP_AHEAD_S", "s", 0.125, 10.0, 0.5,
              "a cage setpoint stamped more than this ahead of the vehicle's time is refused"),
)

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
    *FAILSAFE_SPECS,
    *AT_SEA_SPECS,
    *PRODUCT_SPECS,
    *SENDER_SPECS,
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
#: What the at-sea runtime (estimators, identifier, product law; VehicleContext.at_sea) is built from.
AT_SEA_PARAMS = frozenset({*(s.name for s in AT_SEA_SPECS), *(s.name for s in PRODUCT_SPECS), "CAGE_PERIOD_S",
                           "PLANES_LIM_RAD", "ES_AW_RATE"})
#: The cage target's settings (no controller is rebuilt for them).
CAGE_PARAMS = frozenset({"CAGE_PERIOD_S", "SP_STALE_S"})

#: The thesis's experiment: both improvements off, and every at-sea capability off (the thesis's exact controller).
#: The at-sea capabilities' on/off switches (the law's choice and the bool specs; not the counts they take).
AT_SEA_SWITCHES: tuple[str, ...] = tuple(s.name for s in AT_SEA_SPECS if s.unit in ("bool", "enum"))
THESIS_OVERRIDES: dict[str, float] = {"ES_ANTIWINDUP": 0, "ES_BUMPLESS": 0, **{name: 0 for name in AT_SEA_SWITCHES}}

#: What a scenario's ``[control] controller`` selects (its ``[params]`` then apply on top): the product's
#: defaults, or the thesis's exact controller.
CONTROLLER_PRESETS: dict[str, dict[str, float]] = {"product": {}, "thesis": THESIS_OVERRIDES}


def default_params(**overrides: float) -> ParamStore:
    """A fresh store with the product defaults, then ``overrides`` (validated)."""
    return ParamStore(SPECS, overrides, RULES)


def poles_from_params(params: ParamStore) -> str | np.ndarray:
    """The pole set the parameters select: a name or five complex poles, shape (5,)."""
    choice = POLE_SET_NAMES[int(params["ES_POLE_SET"])]
    if choice != "custom":
        return choice
    return np.array([complex(params[f"ES_P{i}_RE"], params[f"ES_P{i}_IM"]) for i in range(1, 6)])
