"""Identification put together: prepare, both fits, the identified coefficients, Figure 9's check; pure, no I/O."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cagetrack.errors import CagetrackError, OutOfRangeError
from cagetrack.ident.base import MAX_RELATIVE_STD_ERROR, THESIS_LAG_TAU, IdentificationError
from cagetrack.ident.output_error import OutputErrorFit, continuous_model, fit_output_error, simulate_states, zoh
from cagetrack.ident.prepare import IdentData, RunLog, prepare
from cagetrack.ident.thesis import ThesisFit, fit_thesis
from cagetrack.vehicle import VehicleCoefficients


@dataclass(frozen=True)
class Identification:
    """Everything one identification produced.

    Attributes
    ----------
    data : IdentData
    thesis : ThesisFit
        The literal eq 46/49 regression (always computed, for comparison).
    output_error : OutputErrorFit or None
        None when ``method="thesis"``.
    method : str
        Which fit the identified coefficients come from.
    coefficients : VehicleCoefficients
        ``base`` with Zw, Zq, Mw, Mq replaced by the chosen fit's estimates.
    """

    data: IdentData
    thesis: ThesisFit
    output_error: OutputErrorFit | None
    method: str
    coefficients: VehicleCoefficients

    def estimates(self) -> dict[str, float]:
        """The chosen method's four estimates."""
        src = self.output_error if self.method == "output-error" else self.thesis
        assert src is not None
        return src.estimates()


METHODS = ("output-error", "thesis")


def identify(log: RunLog, base: VehicleCoefficients,
             window_s: tuple[float | None, float | None] = (None, None),
             planes_lag_tau: float | None = THESIS_LAG_TAU, kinematics: str = "linear",
             method: str = "output-error", name: str | None = None,
             max_rel_std_error: float = MAX_RELATIVE_STD_ERROR) -> Identification:
    """Identify Zw, Zq, Mw, Mq from a run log (IV.B) and return new coefficients.

    Parameters
    ----------
    log : RunLog
    base : VehicleCoefficients
        Known and first-principles values, held fixed; also the speed ``U``.
    window_s, planes_lag_tau, kinematics
        See :func:`prepare`.
    method : {"output-error", "thesis"}
        Which estimates go into the returned coefficients; the thesis fit is always run
        (its ill-conditioning check guards both).
    name : str, optional
        Name of the identified vehicle.
    max_rel_std_error : float
        See :func:`fit_output_error`.

    Raises
    ------
    IllConditionedError
        The run does not excite the model.
    CagetrackError
        Bad window, non-finite identified values, unknown method.
    """
    if method not in METHODS:
        raise OutOfRangeError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    data = prepare(log, base.U, window_s, planes_lag_tau, kinematics)
    thesis = fit_thesis(data, base)
    oe = fit_output_error(data, base, max_rel_std_error=max_rel_std_error) if method == "output-error" else None
    est = oe.estimates() if oe is not None else thesis.estimates()
    try:
        coeffs = base.replace(name=name or f"{base.name} identified", **est)
    except CagetrackError as exc:
        raise IdentificationError(f"identified coefficients are not a valid vehicle: {exc}") from exc
    return Identification(data=data, thesis=thesis, output_error=oe, method=method, coefficients=coeffs)


def modelled_response(ident: Identification) -> dict[str, np.ndarray]:
    """Measured and modelled heave, pitch rate, pitch and depth over the window (Figure 9).

    The modelled states come from simulating the identified model from the measured
    initial state with the lagged planes (Appendix C's check); for the output-error method
    that is the fit itself, depth included. For the thesis method depth integrates the
    modelled ``w - U theta`` plus the measured mean depth rate (Appendix C adds a linear
    trend the same way).

    Returns
    -------
    dict of str to ndarray, each shape (n,)
        ``t_s``, ``w_meas``, ``w_model``, ``q_meas``, ``q_model``, ``theta_meas``,
        ``theta_model``, ``depth_meas``, ``depth_model``.
    """
    d = ident.data
    if ident.output_error is not None:
        sim = ident.output_error.modelled
        w_abs = sim[:, 0] + d.means["w"]
        th_abs = sim[:, 2] + d.means["theta"]
        depth = sim[:, 3] + np.mean(d.depth_m)
    else:
        c = ident.coefficients
        As, Bs = continuous_model(c, np.array([c.Zw, c.Zq, c.Mw, c.Mq]), d.U_m_s)
        Ad, Bd = zoh(As[:3, :3], Bs[:3, :1], d.dt_s)
        sim = simulate_states(Ad, Bd, np.array([d.w[0], d.q[0], d.theta[0]]), d.planes[:, None])
        w_abs = sim[:, 0] + d.means["w"]
        th_abs = sim[:, 2] + d.means["theta"]
        zdot = w_abs - d.U_m_s * th_abs
        zdot = zdot - np.mean(zdot) + d.means["depth_rate"]
        depth = d.depth_m[0] + np.concatenate([[0.0], np.cumsum(zdot[:-1]) * d.dt_s])
    return {"t_s": d.t_s, "w_meas": d.w + d.means["w"], "w_model": w_abs,
            "q_meas": d.q + d.means["q"], "q_model": sim[:, 1] + d.means["q"],
            "theta_meas": d.theta + d.means["theta"], "theta_model": th_abs,
            "depth_meas": d.depth_m, "depth_model": depth}
