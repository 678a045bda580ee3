"""Parameter identification from logged runs (Keller 2002, section IV.B, Appendix C).

The package's modules are pure estimation and do no I/O, except :mod:`cagetrack.ident.logs`
(:func:`read_run_log`, :func:`read_tlog`), which reads runs through :mod:`cagetrack.recording`:

- :mod:`~cagetrack.ident.first_principles`: plane lift, ``Zdpl``, ``Mdpl``, ``Mtheta`` (eq 44-47);
- :mod:`~cagetrack.ident.prepare`: :class:`RunLog`, window, planes lag, heave from depth rate, :class:`IdentData`;
- :mod:`~cagetrack.ident.thesis`: the thesis's regression (eq 46, 49);
- :mod:`~cagetrack.ident.output_error`: the output-error fit;
- :mod:`~cagetrack.ident.identify`: the two put together, :func:`identify`, :func:`modelled_response`.

The pipeline:

1. :func:`prepare` turns a run log into identification data: heave velocity from depth
   rate and pitch (``w`` is not measured), the planes through Appendix C's first-order lag
   ``lagdsp(i) = (1 - tau) lagdsp(i-1) + tau dsp(i-1)``, a time window, de-meaned signals.
2. :func:`fit_thesis` is the thesis's regression taken literally: eq 46 (heave) and eq 49
   (pitch), Euler-discretised, added-mass cross terms ignored, ``m, Zw_dot, Iyy, Mq_dot,
   Zdpl, Mdpl, Mtheta`` held fixed, ``H = [w q]``, solved with ``numpy.linalg.lstsq``.
3. :func:`fit_output_error` keeps the thesis's structure (the same parameters fixed, the
   same four estimated) but fits the model the plant really is: eq 36 with its added-mass
   cross terms (``Zq_dot``, ``Mw_dot`` known, from the base coefficients), discretised
   exactly (zero-order hold) at the sample time, simulated from the lagged planes and fitted
   to the measured depth rate, pitch rate, pitch and depth (output error,
   ``scipy.optimize.least_squares``).

Why (3): at 8 Hz the pitch mode (about -9 rad/s) is far too fast for Euler's
``(1 + a dt)`` (``exp(-9.2 * 0.125) = 0.32`` against ``1 - 1.15 = -0.15``), the cross terms
are large for ARIES (``Zq_dot = Mw_dot = -122 kg m`` against ``m - Zw_dot = 456 kg``), and
with noisy sensors the regressors of eq 46/49 are themselves noisy, which biases any
equation-error least squares towards zero however long the run. Output error puts the
noise only where it is (on the measurements; the planes command is known exactly) and is
consistent. The literal thesis fit is kept and reported so the difference can be measured.

Sign note: eq 35 gives ``zdot = w cos(theta) - U sin(theta)``, so
``w = (zdot + U sin(theta)) / cos(theta)``; IV.B.2 prints a minus, which contradicts eq 35
and eq 36 (``zdot = w - U theta``). We invert eq 35 (``kinematics="eq35"``) or, for the
simulator's linear plant, eq 36 (``kinematics="linear"``, the default).
"""

from cagetrack.ident.base import (
    COND_LIMIT,
    ESTIMATED,
    KINEMATICS,
    MAX_RELATIVE_STD_ERROR,
    RUNAWAY_FACTOR,
    THESIS_LAG_TAU,
    WARN_RELATIVE_STD_ERROR,
    IdentificationError,
    IllConditionedError,
    ModelMismatchError,
)
from cagetrack.ident.first_principles import (
    mdpl_first_principles,
    mtheta_first_principles,
    plane_lift_N_per_rad,
    zdpl_first_principles,
)
from cagetrack.ident.identify import METHODS, Identification, identify, modelled_response
from cagetrack.ident.logs import read_run_log, read_tlog, run_log
from cagetrack.ident.output_error import OutputErrorFit, fit_output_error, simulate_states
from cagetrack.ident.prepare import IdentData, RunLog, heave_from_depth_rate, lag_planes, parse_window, prepare
from cagetrack.ident.thesis import RegressionFit, ThesisFit, fit_thesis

__all__ = [
    "COND_LIMIT", "ESTIMATED", "KINEMATICS", "MAX_RELATIVE_STD_ERROR", "METHODS", "RUNAWAY_FACTOR",
    "THESIS_LAG_TAU", "WARN_RELATIVE_STD_ERROR", "IdentData", "Identification", "IdentificationError",
    "IllConditionedError", "ModelMismatchError", "OutputErrorFit", "RegressionFit", "RunLog", "ThesisFit",
    "fit_output_error", "fit_thesis", "heave_from_depth_rate", "identify", "lag_planes", "mdpl_first_principles",
    "modelled_response", "mtheta_first_principles", "parse_window", "plane_lift_N_per_rad", "prepare",
    "read_run_log", "read_tlog", "run_log", "simulate_states", "zdpl_first_principles",
]
