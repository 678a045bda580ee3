"""What every mode sees: the latest measurements, the cage target, the controllers.

Pure data and controllers; no sockets and no clock (time comes in with each sample).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from cagetrack.errors import OutOfRangeError, require_finite
from cagetrack.events import Event as Event  # re-exported: the traces (shared layer) keep the events
from cagetrack.params import ParamStore
from cagetrack.vehicle import VehicleCoefficients, design_model, full_model, planes_to_depth_gain
from vehicle_agent.cage_target import CageTarget
from vehicle_agent.controllers.error_space import ErrorSpaceController, ErrorSpaceDesign, design_error_space
from vehicle_agent.controllers.product import (
    FeedforwardBank,
    ProductController,
    ProductDesign,
    ProductWeights,
    design_feedforward_bank,
    design_product,
)
from vehicle_agent.controllers.sliding_mode import SlidingModeController, SlidingModeGains
from vehicle_agent.estimators.cage import IDENT_LAG_S, CageEstimator, CageIdentifier
from vehicle_agent.estimators.cage_predictor import GRID_DT_S, CagePredictor
from vehicle_agent.estimators.vehicle import DEPTH_SD_M, PITCH_RATE_SD_RAD_S, PITCH_SD_RAD, VehicleEstimator
from vehicle_agent.params import (
    AT_SEA_PARAMS,
    AT_SEA_SWITCHES,
    CAGE_PARAMS,
    ES_CONTROLLER_PARAMS,
    ES_DESIGN_PARAMS,
    SMC_PARAMS,
    poles_from_params,
)

#: Error-space designs kept (by their inputs): a ground station toggling a design parameter
#: between a few values redesigns each once; a sweep through many values keeps memory bounded.
DESIGN_CACHE_SIZE = 32

#: The controllers' sample time (the HIL sensor rate, 8 Hz).
CONTROL_DT_S = 0.125


@functools.lru_cache(maxsize=DESIGN_CACHE_SIZE)
def error_space_design(coeffs: VehicleCoefficients, cage_period_s: float, poles: str | tuple[complex, ...],
                       dt_s: float = CONTROL_DT_S) -> ErrorSpaceDesign:
    """:func:`design_error_space` on the design model of ``coeffs``, memoised by its inputs.

    The cached design is shared by every controller built on it, so its arrays are made
    read-only. A refused design (DesignError) is not cached.
    """
    design = design_error_space(design_model(coeffs), cage_period_s, poles, dt_s)
    for array in (design.E, design.F, design.poles, design.K, design.Ec, design.Fc, design.Ecd, design.Fcd):
        array.flags.writeable = False
    return design


@functools.lru_cache(maxsize=DESIGN_CACHE_SIZE)
def product_design(coeffs: VehicleCoefficients, periods_s: tuple[float, ...], weights: ProductWeights,
                   aw_rate_rad_s: float, dt_s: float = CONTROL_DT_S, preview_steps: int = 0) -> ProductDesign:
    """:func:`design_product` for the cage periods ``periods_s``, memoised (arrays read-only, shared)."""
    design = design_product(coeffs, tuple(2.0 * math.pi / p for p in periods_s), dt_s, weights, aw_rate_rad_s,
                            preview_steps)
    for array in design.arrays():
        array.flags.writeable = False
    return design


@functools.lru_cache(maxsize=DESIGN_CACHE_SIZE)
def feedforward_bank(coeffs: VehicleCoefficients, peak_period_s: float, n: int, lo: float, hi: float,
                     weights: ProductWeights, aw_rate_rad_s: float) -> FeedforwardBank:
    """:func:`design_feedforward_bank` on ``n`` frequencies evenly from ``lo`` to ``hi`` times the peak's, memoised
    (the plant of :func:`product_design`'s at the peak)."""
    design = product_design(coeffs, (peak_period_s,), weights, aw_rate_rad_s)
    w0 = 2.0 * math.pi / peak_period_s
    # evenly over the band, shifted so one lands on the peak itself (a regular cage is then one oscillator)
    step = (hi - lo) / (n - 1) if n > 1 else 0.0
    first = 1.0 - step * round((1.0 - lo) / step) if n > 1 else 1.0
    omegas = tuple(w0 * (first + step * i) for i in range(n))
    bank = design_feedforward_bank(design, omegas)
    for array in (bank.Q, bank.Pi, bank.Gamma):
        array.flags.writeable = False
    return bank


#: The AR predictor runs up to this much (s) past its newest grid sample beyond the preview's horizon: the age of the
#: newest reading when the planes act (the link's latency, 0.7 s in at-sea-link, up to 1 s in sea-states.toml, plus a
#: lost reading or two). Readings older than that: the cage estimator's own model is carried forward instead.
PREDICTOR_LATENCY_S = 2.0


#: The feedforward bank spans this band of the identified peak frequency. Measured on JONSWAP seas (Tp 12..25 s,
#: seeds 1, 2): 0.8..2.0 beat 0.6..1.8, 0.7..1.4 and 0.8..1.3 (the identified peak lies low of the heave's
#: energy, and the fast components are those the plant lags most).
BANK_BAND = (0.8, 2.0)
#: The stiff weight (PRD_STF_*) is judged only on a record at least this long (s): a short record's spread
#: understates an irregular sea's (measured, JONSWAP Tp 20 s, Hs 1 m: 0.31 of its bound over 27 s, 0.42..0.46 over
#: 95..180 s).
STIFF_MIN_RECORD_S = 90.0
#: The bank is re-set when the identified peak moves by more than this share (it wanders in an irregular sea).
BANK_RESET_SHARE = 0.1
#: The bank drives the feedforward only on an irregular cage: the identification's single-peak fit leaves more
#: than this share of the record's sd (a sine with Appendix A noise ~0.13; a JONSWAP sea more). On a regular cage
#: the bank's close frequencies would take their beat period (minutes at 30 s) to tell the one line apart.
BANK_FIT_RATIO = 0.3


if TYPE_CHECKING:
    from vehicle_agent.failsafe import BlindAscent

#: What any vehicle's sensors can read, per SensorSample field: (min, max). Far wider than ARIES
#: flies; a reading outside is a sensor or link fault, not a state to control on.
PHYSICAL_RANGE: dict[str, tuple[float, float]] = {
    "depth_m": (-100.0, 11_000.0),
    "pitch_rad": (-math.pi, math.pi),
    "pitch_rate_rad_s": (-10.0, 10.0),
    "depth_rate_m_s": (-20.0, 20.0),
}
_RANGES = tuple(PHYSICAL_RANGE[n] for n in ("depth_m", "pitch_rad", "pitch_rate_rad_s", "depth_rate_m_s"))


@dataclass(frozen=True)
class SensorSample:
    """One measurement of the vehicle (the HIL sensor message, decoded).

    Attributes
    ----------
    t_s : float
        Time of the sample.
    depth_m : float
        Depth, positive down.
    pitch_rad : float
    pitch_rate_rad_s : float
    depth_rate_m_s : float
        Depth rate (for telemetry and identification; the controllers do not use it).
    """

    t_s: float
    depth_m: float
    pitch_rad: float
    pitch_rate_rad_s: float
    depth_rate_m_s: float = 0.0

    def __post_init__(self) -> None:
        # the common case in one expression: every value within its range (NaN and inf are not); else the
        # checks one by one, which say what is wrong
        (z_lo, z_hi), (th_lo, th_hi), (q_lo, q_hi), (zr_lo, zr_hi) = _RANGES
        try:
            if (math.isfinite(self.t_s) and z_lo <= self.depth_m <= z_hi and th_lo <= self.pitch_rad <= th_hi
                    and q_lo <= self.pitch_rate_rad_s <= q_hi and zr_lo <= self.depth_rate_m_s <= zr_hi):
                return
        except TypeError:  # not a number: said below
            pass
        require_finite(t_s=self.t_s, depth_m=self.depth_m, pitch_rad=self.pitch_rad,
                       pitch_rate_rad_s=self.pitch_rate_rad_s, depth_rate_m_s=self.depth_rate_m_s)
        # A finite but absurd reading (e.g. pitch 1e308) would overflow the controllers' states
        # to inf/NaN for good; no vehicle reads these, so they are refused like NaN.
        for name, (lo, hi) in PHYSICAL_RANGE.items():
            value = getattr(self, name)
            if not lo <= value <= hi:
                raise OutOfRangeError(f"sensor {name} = {value:g} outside any vehicle's range [{lo:g}, {hi:g}]")


#: Identified periods are rounded to this (s) before a design: the memo then serves near repeats.
PERIOD_RESOLUTION_S = 0.01
#: Identified periods closer than this (relative) to a stronger one are dropped: one peak for the internal model.
MIN_SEPARATION = 0.05
#: Identified peaks weaker than this share of the strongest are dropped from the internal model.
MIN_RELATIVE_AMPLITUDE = 0.5
#: A sample whose innovation exceeds this many standard deviations (the filter's prior plus the sensor's) on
#: any channel is not used by the vehicle estimator: one absurd reading must not corrupt its bias for good.
INNOVATION_GATE_SIGMA = 6.0
#: Gated samples in a row after which the estimator restarts from the sample (keeping its bias): then the
#: filter, not the sensor, was wrong (the sensor failsafes judge the sensor).
INNOVATION_REINIT_N = 5
#: The sensors' variances (depth, pitch, pitch rate), as floats.
_SENSOR_VAR_F = tuple(float(v) for v in np.array([DEPTH_SD_M, PITCH_SD_RAD, PITCH_RATE_SD_RAD_S]) ** 2)


class AtSea:
    """The at-sea capabilities at runtime (issue 13): estimators, identification, the product law.

    Built only when a capability is on (:meth:`wanted`): with the thesis's controller the
    vehicle carries none of it and flies exactly the thesis's code path.

    Parameters
    ----------
    coeffs : VehicleCoefficients
        Design coefficients.
    params : ParamStore
    """

    def __init__(self, coeffs: VehicleCoefficients, params: ParamStore) -> None:
        self.coeffs = coeffs
        self.vest: VehicleEstimator | None = None
        self.cest: CageEstimator | None = None
        self.ident: CageIdentifier | None = None
        self.law: ProductController | None = None
        #: The cage's AR predictor (PRV_ENABLE), and the steps the law previews.
        self.predictor: CagePredictor | None = None
        self.preview_steps = 0
        #: The feedforward bank's cage estimator (FF_BANK) and the peak period it is set for.
        self.best: CageEstimator | None = None
        self.bank_peak_s: float | None = None
        #: The identification found the cage irregular (BANK_FIT_RATIO): the bank drives the feedforward.
        self.irregular = False
        self.periods_s: tuple[float, ...] = ()
        #: The law carries the stiff weight (PRD_STF_*: a long-period, low-demand cage identified).
        self.stiff = False
        self._model = full_model(coeffs)
        #: planes_to_depth_gain of _model by period (s): judged again on every record with the same period.
        self._gain_memo: dict[float, float] = {}
        #: The preview's instants after ``at`` (s), by preview steps.
        self._preview_tau: dict[int, np.ndarray] = {}
        self.vest_bias = False
        #: Samples in a row the vehicle estimator's innovation gate refused.
        self.gated_in_a_row = 0
        #: Stamp of the newest cage reading taken (None before the first).
        self.latest_stamp_s: float | None = None
        self.configure(params)

    @staticmethod
    def wanted(params: ParamStore) -> bool:
        """Whether any at-sea capability is on."""
        return any(params[n] for n in AT_SEA_SWITCHES)

    def configure(self, params: ParamStore) -> None:
        """(Re)build from the parameters; an estimator whose switch stays on keeps its state.

        Raises DesignError (and changes nothing) when the parameters give no design.
        """
        self.params = params
        self.product = bool(params["TRK_LAW"])
        self.bias = bool(params["EST_BIAS"]) and bool(params["EST_ENABLE"])
        self.lat_comp = bool(params["LAT_COMP"])
        self.handoff_phase = bool(params["HANDOFF_PHASE"])
        self.nfreq = int(params["CAGE_NFREQ"]) if params["CAGE_ID"] else 1
        self.weights = ProductWeights(depth_m=params["PRD_DEPTH_M"], pitch_rad=params["PRD_PITCH_RAD"],
                                      planes_rad=params["PRD_PLANES_RAD"], integral_m_s=params["PRD_IM_M_S"],
                                      oscillator_m_s=params["PRD_IM_M_S"])
        # the stiff weight (long-period, low-demand cages): the law's depth weight only; scheduled on identification
        self.stiff_weights = dataclasses.replace(self.weights, depth_m=params["PRD_STF_DEPTH_M"])
        self.limit_rad = min(params["PLANES_LIM_RAD"], self.coeffs.planes_limit_rad)
        preview = bool(params["PRV_ENABLE"]) and self.product
        self.preview_steps = int(round(params["PRV_HORIZON_S"] / CONTROL_DT_S)) if preview else 0
        periods = self.periods_s if params["CAGE_ID"] and self.periods_s else (float(params["CAGE_PERIOD_S"]),)
        law = None
        if self.product:
            law = ProductController(self._design(periods), self.limit_rad, params["PRD_IM_CLIP_M"],
                                    params["PRD_FF_MAX"], params["PRD_FB_CLIP_M"])
            if self.law is not None and self.law.design.Sim.shape == law.design.Sim.shape:
                law.xi = self.law.xi.copy()
        self.law = law
        if params["EST_ENABLE"]:
            if self.vest is None or self.vest_bias != self.bias:
                self.vest = VehicleEstimator(self.coeffs, CONTROL_DT_S, bias=self.bias)
                self.vest_bias = self.bias
        else:
            self.vest = None
        if self.product or self.lat_comp or self.handoff_phase or params["CAGE_ID"]:
            if self.cest is None:
                self.cest = CageEstimator(tuple(2.0 * math.pi / p for p in periods), reading_sd_m=params["CEST_SD_M"])
        else:
            self.cest = None
        if params["CAGE_ID"]:
            if self.ident is None or self.ident.n_peaks != self.nfreq:
                self.ident = CageIdentifier(n_peaks=self.nfreq, lag_s=IDENT_LAG_S)
        else:
            self.ident = None
        self.periods_s = periods
        omegas = self._omegas(periods)
        if self.cest is not None and not np.array_equal(np.asarray(omegas), self.cest.omegas_rad_s):
            self.cest.set_omegas(omegas)
        if preview and self.cest is not None:
            order, window = int(params["PRV_AR_ORDER"]), float(params["PRV_AR_WINDOW_S"])
            if self.predictor is None or (self.predictor.order, self.predictor.window_s) != (order, window):
                # the recursion runs the horizon past the instant the planes act, and that instant is up to the
                # readings' latency past the newest reading (PREDICTOR_LATENCY_S; older readings: the fallback)
                self.predictor = CagePredictor(order, window, max_ahead_s=params["PRV_HORIZON_S"] + PREDICTOR_LATENCY_S)
        else:
            self.predictor = None
        self.bank_n = int(params["FF_BANK_N"]) if params["FF_BANK"] and self.product else 0
        if self.bank_n:
            if self.best is None or len(self.best.omegas_rad_s) != self.bank_n:
                self.best = None
                self.bank_peak_s = None
            self._follow_bank(periods[0])
        else:
            self.best = None
            self.bank_peak_s = None

    def _new_bank_estimator(self, omegas: tuple[float, ...]) -> CageEstimator:
        return CageEstimator(omegas, reading_sd_m=self.params["CEST_SD_M"],
                             harmonic_q_m2_s=self.params["FF_BANK_Q"])

    def _follow_bank(self, peak_s: float) -> None:
        """Set the law's feedforward bank for the peak period ``peak_s`` (re-set only when it moved enough)."""
        if self.law is None or not self.bank_n:
            return
        if self.bank_peak_s is None or abs(peak_s - self.bank_peak_s) > BANK_RESET_SHARE * self.bank_peak_s:
            self.bank_peak_s = round(peak_s / PERIOD_RESOLUTION_S) * PERIOD_RESOLUTION_S
            bank = feedforward_bank(self.coeffs, self.bank_peak_s, self.bank_n, *BANK_BAND, self.weights,
                                    float(self.params["ES_AW_RATE"]))
            if self.best is None:
                self.best = self._new_bank_estimator(bank.omegas_rad_s)
            else:
                self.best.set_omegas(bank.omegas_rad_s)
        bank = feedforward_bank(self.coeffs, self.bank_peak_s, self.bank_n, *BANK_BAND, self.weights,
                                    float(self.params["ES_AW_RATE"]))
        self.law.bank = bank if self.irregular else None

    @staticmethod
    def _omegas(periods_s: tuple[float, ...]) -> tuple[float, ...]:
        return tuple(2.0 * math.pi / p for p in periods_s)

    def _design(self, periods_s: tuple[float, ...], stiff: bool | None = None) -> ProductDesign:
        key = tuple(round(p / PERIOD_RESOLUTION_S) * PERIOD_RESOLUTION_S for p in periods_s)
        stiff = self.stiff if stiff is None else stiff
        return product_design(self.coeffs, key, self.stiff_weights if stiff else self.weights,
                              float(self.params["ES_AW_RATE"]), CONTROL_DT_S, self.preview_steps)

    def _wants_stiff(self, period_s: float, record_sd_m: float) -> bool:
        """Whether the cage is a long-period, low-demand one: the identified peak period ``period_s`` at least
        PRD_STF_MIN_T_S, and twice the record's standard deviation ``record_sd_m`` (an irregular sea's
        significant amplitude Hs / 2; 1.4 x a sine's amplitude) at most PRD_STF_DEMAND of the planes'
        authority bound at that period."""
        if period_s < self.params["PRD_STF_MIN_T_S"]:
            return False
        gain = self._gain_memo.get(period_s)
        if gain is None:  # the accepted estimate's period: the same one until the next acceptance
            if len(self._gain_memo) >= DESIGN_CACHE_SIZE:
                self._gain_memo.clear()
            gain = self._gain_memo[period_s] = planes_to_depth_gain(self._model, period_s)
        bound_m = self.limit_rad * gain
        return 2.0 * record_sd_m <= self.params["PRD_STF_DEMAND"] * bound_m

    # --- the step ---------------------------------------------------------------------------

    def restart_cage(self, history: Iterable[tuple[float, float]], t_s: float) -> None:
        """A fresh cage estimator (and identifier) fed ``history`` of (depth m, stamp s) readings, oldest first,
        then predicted to ``t_s``: after the vehicle's time was re-based, or to forget the cage's phase."""
        if self.cest is not None:
            self.cest = CageEstimator(tuple(self.cest.omegas_rad_s), reading_sd_m=self.params["CEST_SD_M"])
        if self.ident is not None:
            self.ident = CageIdentifier(n_peaks=self.nfreq, lag_s=IDENT_LAG_S)
        if self.best is not None:
            self.best = self._new_bank_estimator(tuple(self.best.omegas_rad_s))
        if self.predictor is not None:
            p = self.predictor
            self.predictor = CagePredictor(p.order, p.window_s, max_ahead_s=p.ahead_steps * GRID_DT_S)
        self.latest_stamp_s = None
        for depth_m, stamp_s in history:
            self.on_setpoint(depth_m, stamp_s)
        c = self.cest
        if c is not None and c.initialised and c.t_s is not None and t_s > c.t_s:
            c.predict_to(t_s)
        c = self.best
        if c is not None and c.initialised and c.t_s is not None and t_s > c.t_s:
            c.predict_to(t_s)

    def on_setpoint(self, depth_m: float, stamp_s: float) -> None:
        """A relayed cage reading (accepted by the cage target): to the cage estimator and the identifier."""
        self.latest_stamp_s = stamp_s
        if self.cest is not None:
            self.cest.update(depth_m, stamp_s)
            if self.predictor is not None:
                # the reading itself (the filter's gate refuses an irregular sea's fast wave groups after a model
                # switch; the predictor has a gate of its own)
                self.predictor.record(depth_m, stamp_s)
        if self.best is not None:
            self.best.update(depth_m, stamp_s)
        if self.ident is not None:
            self.ident.add(depth_m, stamp_s)

    def sense(self, sample: SensorSample, trusted: bool, planes_rad: float) -> str | None:
        """The estimators' step: predict over the step flown with ``planes_rad``, update if ``trusted``.

        Returns what changed in the cage model (a new set of identified periods), for an event, or None.
        """
        v = self.vest
        if v is not None:
            if not v.initialised:
                if trusted:
                    v.reset(sample.depth_m, sample.pitch_rad, sample.pitch_rate_rad_s)
            else:
                v.predict(planes_rad)
                if trusted:
                    self._update_gated(v, sample)
        c = self.cest
        if c is not None and c.initialised and c.t_s is not None and sample.t_s > c.t_s:
            c.predict_to(sample.t_s)  # (a reading stamped ahead of the vehicle's clock may have taken it past)
        c = self.best
        if c is not None and c.initialised and c.t_s is not None and sample.t_s > c.t_s:
            c.predict_to(sample.t_s)
        if self.predictor is not None:
            self.predictor.poll(sample.t_s)
        if self.ident is not None:
            return self._follow_identification(sample)
        return None

    def _update_gated(self, v: VehicleEstimator, sample: SensorSample) -> None:
        # float math on the three channels (the same IEEE operations as on arrays: sqrt is correctly rounded)
        (z, theta, q), (p_z, p_theta, p_q) = v.measured_prior()
        var_z, var_theta, var_q = _SENSOR_VAR_F
        g = INNOVATION_GATE_SIGMA
        if (abs(sample.depth_m - z) <= g * math.sqrt(p_z + var_z)
                and abs(sample.pitch_rad - theta) <= g * math.sqrt(p_theta + var_theta)
                and abs(sample.pitch_rate_rad_s - q) <= g * math.sqrt(p_q + var_q)):
            v.update(sample.depth_m, sample.pitch_rad, sample.pitch_rate_rad_s)
            self.gated_in_a_row = 0
            return
        self.gated_in_a_row += 1
        if self.gated_in_a_row >= INNOVATION_REINIT_N:
            v.reset(sample.depth_m, sample.pitch_rad, sample.pitch_rate_rad_s, keep_bias=True)
            self.gated_in_a_row = 0

    def _follow_identification(self, sample: SensorSample) -> str | None:
        assert self.ident is not None
        judged = self.ident.judged
        accepted = self.ident.poll(sample.t_s)
        est = self.ident.accepted
        if self.ident.judged == judged or est is None or not self.periods_s:
            return None
        # the stiff weight, judged on every record (its demand settles as the record grows), only on a long one
        stiff = (self.product and self.ident.latest_span_s >= STIFF_MIN_RECORD_S
                 and self._wants_stiff(float(est.periods_s[0]), self.ident.latest_sd_m))
        if not accepted:
            if stiff == self.stiff:
                return None
            key = self.periods_s
        else:
            self.irregular = est.fit_ratio > BANK_FIT_RATIO
            if self.law is not None and self.bank_n and self.periods_s:
                self._follow_bank(self.periods_s[0])
            # the strongest first (identify_periods' order); insignificant ones dropped, the strongest always kept
            floor = self.params["PRD_MIN_AMP_M"]
            floor = max(floor, MIN_RELATIVE_AMPLITUDE * est.amplitudes_m[0])
            periods = tuple(float(p) for i, (p, a) in enumerate(zip(est.periods_s, est.amplitudes_m, strict=True))
                            if i == 0 or a >= floor)
            kept: list[float] = []
            for p in periods:  # a period within SEPARATION of a stronger one is the same peak for the internal model
                if all(abs(p - q) > MIN_SEPARATION * q for q in kept):
                    kept.append(p)
            key = tuple(round(p / PERIOD_RESOLUTION_S) * PERIOD_RESOLUTION_S for p in kept)
            if key == self.periods_s and stiff == self.stiff:
                return None
        try:
            design = self._design(key, stiff) if self.law is not None else None
        except ValueError as exc:  # DesignError: keep flying the model we have
            return f"cage periods identified ({', '.join(f'{p:.2f}' for p in key)} s) but no design: {exc}"
        x, b = self.plant_state(sample)
        w_old = self.cage_state(sample.t_s)
        if self.cest is not None:
            self.cest.set_omegas(self._omegas(key))
        self.periods_s = key
        self.stiff = stiff
        if self.law is not None and w_old is not None:
            w_new = self.cage_state(sample.t_s)
            assert w_new is not None
            assert design is not None
            self.law.set_design(design, x, b, w_old, w_new)
        self._follow_bank(key[0])
        return ("cage periods identified: " + ", ".join(f"{p:.2f}" for p in key) + " s (internal model redesigned"
                + (", stiff weight)" if stiff else ")"))

    def plant_state(self, sample: SensorSample) -> tuple[np.ndarray, np.ndarray]:
        """(w, q, theta, z) and the bias (N, N m): estimated, or from the sample (heave from the depth rate)."""
        v = self.vest
        if v is not None and v.initialised:
            return v.x_hat, (v.bias_hat if self.bias else np.zeros(2))
        w = sample.depth_rate_m_s + self.coeffs.U * sample.pitch_rad  # zdot = w - U theta
        return np.array([w, sample.pitch_rate_rad_s, sample.pitch_rad, sample.depth_m]), np.zeros(2)

    def cage_state(self, t_s: float) -> np.ndarray | None:
        """The cage state ``[m, c1, s1, ...]`` at ``t_s`` (LAT_COMP), else at the newest reading's stamp."""
        c = self.cest
        if c is None or not c.initialised or c.t_s is None:
            return None
        # LAT_COMP: predicted to the instant the planes act; else the newest reading taken as now
        at = t_s if self.lat_comp or self.latest_stamp_s is None else self.latest_stamp_s
        w = self._at(c, at)
        if self.law is not None:
            # FF_BANK: the law's feedforward reads the bank's cage at the same instant
            self.law.w_bank = self._at(self.best, at) if self.law.bank is not None else None
            self.law.preview = self._preview(at, w)
        return w

    def _preview(self, at: float, w: np.ndarray | None) -> np.ndarray | None:
        """The cage at ``at`` and the law's preview steps after it (PRV_ENABLE): the AR predictor's, else (not
        fitted yet, or the readings too old for it) the cage estimator's own model carried forward."""
        if self.predictor is None or not self.preview_steps or w is None or self.cest is None:
            return None
        tau = self._preview_tau.get(self.preview_steps)
        if tau is None:
            tau = self._preview_tau[self.preview_steps] = CONTROL_DT_S * np.arange(self.preview_steps + 1)
        r = self.predictor.predict(at + tau)
        if r is not None:
            return r
        omegas = self.cest.omegas_rad_s
        phase = np.outer(tau, omegas)
        return np.asarray(w[0] + np.cos(phase) @ w[1::2] - np.sin(phase) @ w[2::2])

    @staticmethod
    def _at(c: CageEstimator | None, at: float) -> np.ndarray | None:
        if c is None or not c.initialised or c.t_s is None:
            return None
        return c.state_at(at)

    def trim(self) -> tuple[float, float]:
        """(planes rad, pitch rad) that balance the estimated bias at rest in depth; zeros without EST_BIAS."""
        if not self.bias or self.vest is None or not self.vest.initialised:
            return 0.0, 0.0
        return self.vest.trim_planes_rad(), self.vest.trim_pitch_rad()


@dataclass
class StepOutput:
    """Telemetry of one step (SI units); None where the active controller has no value."""

    planes_rad: float = 0.0
    command_m: float | None = None
    error_m: float | None = None
    ucomp_rad: float | None = None
    ufb_rad: float | None = None
    sigma: float | None = None
    xcom1: float | None = None
    xcom2: float | None = None
    saturated: bool = False
    gate_open: bool | None = None


@dataclass
class VehicleContext:
    """Shared state of the agent, handed to every mode."""

    coeffs: VehicleCoefficients
    params: ParamStore
    sample: SensorSample | None = None
    last_planes_rad: float = 0.0
    #: Whether a planes command has been applied yet (bumpless needs one to continue from).
    planes_applied: bool = False
    manual_planes_rad: float = 0.0
    hold_depth_m: float | None = None
    #: Whether the latest sample's sensors can be trusted (vehicle_agent.failsafe.SensorMonitor); when not,
    #: ``sample`` carries dead-reckoned values and only SURFACE (blind) and MANUAL may run.
    sensors_trusted: bool = True
    #: The blind ascent SURFACE flies while the sensors are not trusted.
    blind: BlindAscent | None = None
    events: list[Event] = field(default_factory=list)
    smc: SlidingModeController = field(init=False)
    es: ErrorSpaceController = field(init=False)
    cage: CageTarget = field(init=False)
    #: The at-sea capabilities' runtime; None when every one is off (the thesis's controller).
    at_sea: AtSea | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        self.rebuild_controllers()
        self.cage = CageTarget(self.params["CAGE_PERIOD_S"], self.params["SP_STALE_S"])
        self.wire_cage()

    def wire_cage(self) -> None:
        """The cage target predicts with the cage estimator when LAT_COMP is on."""
        a = self.at_sea
        self.cage.predictor = a.cest if a is not None and a.lat_comp else None

    def measured(self) -> tuple[float, float, float]:
        """(q, theta, z) the controllers use: the estimator's with EST_ENABLE, else the sample's."""
        s = self.sample
        assert s is not None
        a = self.at_sea
        if a is not None and a.vest is not None and a.vest.initialised:
            x = a.vest.x_hat
            return float(x[1]), float(x[2]), float(x[3])
        return s.pitch_rate_rad_s, s.pitch_rad, s.depth_m

    @property
    def t_s(self) -> float:
        """Time of the latest sample (0 before the first)."""
        return self.sample.t_s if self.sample else 0.0

    def emit(self, kind: str, text: str, severity: str = "info") -> None:
        """Record an event for telemetry."""
        self.events.append(Event(self.t_s, kind, text, severity))

    def rebuild_controllers(self, changed: Iterable[str] | None = None) -> None:
        """(Re)design the controllers from the current parameters.

        Parameters
        ----------
        changed : iterable of str, optional
            The parameters that changed: only what depends on them is rebuilt (the error-space
            design only for its own inputs, :data:`vehicle_agent.params.ES_DESIGN_PARAMS`,
            and then from the memo :func:`error_space_design` when those inputs were seen
            before); nothing for a parameter no controller is built from. None: everything.

        Raises DesignError (and changes nothing) when the parameters give no design.
        """
        names = None if changed is None else set(changed)
        p = self.params

        def touched(group: frozenset[str]) -> bool:
            return names is None or not names.isdisjoint(group)

        limit = min(p["PLANES_LIM_RAD"], self.coeffs.planes_limit_rad)
        es = smc = None
        old = getattr(self, "es", None)
        if old is None or touched(ES_DESIGN_PARAMS | ES_CONTROLLER_PARAMS):
            design = old.design if old is not None and not touched(ES_DESIGN_PARAMS) else None
            if design is None:
                poles = poles_from_params(p)
                key = poles if isinstance(poles, str) else tuple(complex(x) for x in poles)
                design = error_space_design(self.coeffs, float(p["CAGE_PERIOD_S"]), key, CONTROL_DT_S)
            es = ErrorSpaceController(design, gate_m=p["ES_GATE_M"], planes_limit_rad=limit,
                                      anti_windup=bool(p["ES_ANTIWINDUP"]), aw_rate_rad_s=p["ES_AW_RATE"])
            if old is not None:  # a redesign in flight continues the compensator where it was
                es.xcom = old.xcom.copy()
                es.gate_open = old.gate_open
        if getattr(self, "smc", None) is None or touched(SMC_PARAMS):
            gains = SlidingModeGains(gain=p["SMC_GAIN"], eta=p["SMC_ETA"], phi=p["SMC_PHI"])
            smc = SlidingModeController(gains, planes_limit_rad=limit)
        # built all before any is kept: a refusal above changes nothing
        if es is not None:
            self.es = es
        if smc is not None:
            self.smc = smc
        if touched(AT_SEA_PARAMS):
            if AtSea.wanted(p):
                if self.at_sea is None:
                    self.at_sea = AtSea(self.coeffs, p)
                else:
                    self.at_sea.configure(p)
            else:
                self.at_sea = None
        if hasattr(self, "cage") and touched(CAGE_PARAMS):
            self.cage.period_s = p["CAGE_PERIOD_S"]
            self.cage.stale_s = p["SP_STALE_S"]
        if hasattr(self, "cage"):
            self.wire_cage()

    def check_depth(self, depth_m: float, what: str) -> float:
        """Refuse a depth target outside [DEPTH_MIN_M, DEPTH_MAX_M] or non-finite."""
        require_finite(**{what: depth_m})
        lo, hi = self.params["DEPTH_MIN_M"], self.params["DEPTH_MAX_M"]
        if not lo <= depth_m <= hi:
            raise OutOfRangeError(f"{what} {depth_m:g} m outside the depth limits [{lo:g}, {hi:g}] m")
        return depth_m
