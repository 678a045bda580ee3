"""Tracking envelope: the largest cage amplitude the planes can follow, by period.

Two curves (issue 2, item 6):

* the **authority bound** ``planes_limit * |G(j 2 pi / T)|``, with G the planes-to-depth
  transfer function of the full model (eq 51/52). Zero steady-state error means the depth
  *is* ``A sin(2 pi t / T)``, so the planes must be ``(A / |G|) sin(...)``: no amplitude above
  the bound can be tracked with zero error by any controller;
* the **simulated** largest amplitude each error-space design (designed for the cage period
  T) actually tracks: bisection on the amplitude of in-process runs, judged over the final
  window (the last ``max(40 s, T)``) by one of two criteria:

  - ``"zero"`` (zero error): no step of the window saturates and the RMS error is under
    1 cm. With the loop linear in the window the internal model drives e to 0, so this
    amplitude can never exceed the bound (up to the ZOH's tiny gain change);
  - ``"1cm"`` (practical): the RMS error is under 1 cm, saturation allowed. Planes that
    bang between the limits have a fundamental of up to ``4/pi x 0.4`` rad, and the plant
    filters the harmonics, so this amplitude may exceed the linear bound, but never
    ``4/pi`` times it (plus the 1 cm allowance): :func:`square_wave_bound_m`.

Runs start in the most favourable state: at rest on the cage's mean depth, the cage at its
mean and moving (phase 0), so the initial error is zero and only the planes' authority and
the controller's transient decide. The mean depth is deep (50 m) so that no depth limit
interferes; the plant is linear, so the mean does not matter otherwise. Pure computation:
no files, no clock.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from cagetrack.app.simulate import Trace, run_scenario
from cagetrack.cage import CageMotion
from cagetrack.errors import OutOfRangeError, require_finite
from cagetrack.metrics import SETTLE_BAND_M
from cagetrack.modes import Mode
from cagetrack.scenario import Scenario
from cagetrack.vehicle import full_model, load_coefficients, planes_to_depth_gain

#: The thesis's settings (both options off), for the "thesis" curve.
THESIS_PARAMS: dict[str, float] = {"ES_ANTIWINDUP": 0, "ES_BUMPLESS": 0}
#: The product defaults' options (both on), for the "product" curve.
PRODUCT_PARAMS: dict[str, float] = {"ES_ANTIWINDUP": 1, "ES_BUMPLESS": 1}
ENVELOPE_MEAN_M = 50.0


def authority_bound_m(period_s: float, coeffs: str = "aries", planes_limit_rad: float = 0.4) -> float:
    """``planes_limit_rad * |G(j 2 pi / T)|`` in metres (G: eq 51/52 planes to depth)."""
    require_finite(period_s=period_s, planes_limit_rad=planes_limit_rad)
    if planes_limit_rad <= 0:
        raise OutOfRangeError("planes_limit_rad must be positive")
    return planes_limit_rad * planes_to_depth_gain(full_model(load_coefficients(coeffs)), period_s)


def square_wave_bound_m(period_s: float, coeffs: str = "aries", planes_limit_rad: float = 0.4) -> float:
    """``4/pi`` x :func:`authority_bound_m`: the largest fundamental saturated planes can give."""
    return 4.0 / np.pi * authority_bound_m(period_s, coeffs, planes_limit_rad)


CRITERIA = ("zero", "1cm")


def settle_window_s(period_s: float) -> float:
    """Final window judged: the last 40 s, or one full period if that is longer."""
    return max(40.0, float(period_s))


def default_duration_s(period_s: float) -> float:
    """Run length: long enough for the transient (observed < 100 s) plus the window."""
    return 160.0 + 3.0 * settle_window_s(period_s)


def envelope_scenario(amplitude_m: float, period_s: float, params: Mapping[str, float] | None = None,
                      duration_s: float | None = None, coeffs: str = "aries", controller: str = "thesis") -> Scenario:
    """The run that judges one (amplitude, period): cage tracking from the mean, at rest.

    The design period CAGE_PERIOD_S is set to the cage's period; ``params`` may override
    anything else (e.g. the options). ``controller`` is the scenario's ``[control] controller``:
    the thesis's error-space tracker (its curves: the options in ``params``) or the product's.
    Returns a :class:`Scenario` for :func:`run_scenario`.
    """
    require_finite(amplitude_m=amplitude_m, period_s=period_s)
    if amplitude_m < 0 or period_s <= 0:
        raise OutOfRangeError("amplitude must be non-negative and the period positive")
    if amplitude_m > ENVELOPE_MEAN_M - 1.0:
        raise OutOfRangeError(f"amplitude {amplitude_m:g} m too large for the {ENVELOPE_MEAN_M:g} m mean")
    base = THESIS_PARAMS if controller == "thesis" else {}
    p = {**base, "DEPTH_MAX_M": 200.0, **(params or {}), "CAGE_PERIOD_S": float(period_s)}
    return Scenario(
        name=f"envelope-A{amplitude_m:.3f}-T{period_s:g}", path=None,
        duration_s=duration_s if duration_s is not None else default_duration_s(period_s),
        truth=coeffs, design=coeffs, initial_depth_m=ENVELOPE_MEAN_M,
        cage=CageMotion(ENVELOPE_MEAN_M, float(amplitude_m), float(period_s)),
        mode=Mode.CAGE_TRACKING, controller=controller, params=p,
    )


def final_rms_m(trace: Trace, window_s: float) -> float:
    """RMS of the error over the last ``window_s`` of a trace."""
    last = trace.t_s >= trace.t_s[-1] - window_s + 1e-9
    return float(np.sqrt(np.mean(trace.error_m[last] ** 2)))


def tracks(amplitude_m: float, period_s: float, params: Mapping[str, float] | None = None,
           criterion: str = "zero", tol_m: float = SETTLE_BAND_M, duration_s: float | None = None,
           coeffs: str = "aries", controller: str = "thesis") -> bool:
    """Whether the design for ``period_s`` tracks a cage of that period and ``amplitude_m``.

    True when the RMS error over :func:`settle_window_s` at the end of the run is under
    ``tol_m`` (1 cm) and, for ``criterion="zero"``, no step of that window saturated.
    """
    if criterion not in CRITERIA:
        raise OutOfRangeError(f"criterion {criterion!r} not one of {', '.join(CRITERIA)}")
    sc = envelope_scenario(amplitude_m, period_s, params, duration_s, coeffs, controller)
    trace = run_scenario(sc)
    window = settle_window_s(period_s)
    if criterion == "zero":
        last = trace.t_s >= trace.t_s[-1] - window + 1e-9
        if np.any(trace.saturated[last]):
            return False
    return final_rms_m(trace, window) < tol_m


def max_tracked_amplitude_m(period_s: float, params: Mapping[str, float] | None = None,
                            criterion: str = "zero", hi_m: float | None = None, rel_tol: float = 0.005,
                            duration_s: float | None = None, coeffs: str = "aries",
                            controller: str = "thesis") -> float:
    """Largest amplitude (m) tracked at ``period_s``, by bisection.

    Assumes "tracks" is monotone in the amplitude (checked at the bracket's ends only).
    The bracket is [0, ``hi_m``], ``hi_m`` defaulting to 1.35 x the authority bound (above
    the 4/pi square-wave limit); if even
    ``hi_m`` is tracked, ``hi_m`` is returned. Resolution ``rel_tol`` of the bound.
    """
    bound = authority_bound_m(period_s, coeffs)
    hi = 1.35 * bound if hi_m is None else float(hi_m)
    def ok(a: float) -> bool:
        return tracks(a, period_s, params, criterion, duration_s=duration_s, coeffs=coeffs, controller=controller)
    if ok(hi):
        return hi
    lo = 0.0
    while hi - lo > rel_tol * bound:
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


@dataclass(frozen=True)
class EnvelopePoint:
    """One period of the envelope (metres)."""

    period_s: float
    bound_m: float
    tracked_m: float

    @property
    def ratio(self) -> float:
        """Simulated over bound."""
        return self.tracked_m / self.bound_m


def envelope(periods_s: Iterable[float], params: Mapping[str, float] | None = None,
             criterion: str = "zero", rel_tol: float = 0.005, coeffs: str = "aries",
             controller: str = "thesis") -> list[EnvelopePoint]:
    """Bound and simulated amplitude (by ``criterion``) for each period in ``periods_s``."""
    return [EnvelopePoint(float(T), authority_bound_m(T, coeffs),
                          max_tracked_amplitude_m(T, params, criterion, rel_tol=rel_tol, coeffs=coeffs,
                                                  controller=controller))
            for T in periods_s]

