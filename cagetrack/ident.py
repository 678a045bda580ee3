"""Parameter identification from logged runs (Keller 2002, section IV.B, Appendix C).

Pure estimation, no I/O beyond :func:`read_run_log`. The pipeline:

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

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from struct import error as struct_error

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.signal

from cagetrack.errors import CagetrackError, NonFiniteInputError, OutOfRangeError, require_finite
from cagetrack.vehicle import VehicleCoefficients, mass_matrices

#: Appendix C's planes lag (per sample).
THESIS_LAG_TAU = 0.5
#: H (or the output-error Jacobian, columns scaled) is refused beyond this condition number.
COND_LIMIT = 1e8
#: An estimate whose one-sigma standard error exceeds this share of its size is refused:
#: the data do not even fix its sign. Its size is the smaller of the estimate and the
#: base (prior) value, so a wild estimate cannot make its own error look small.
MAX_RELATIVE_STD_ERROR = 1.0
#: An estimate more than this many times its starting value is refused: the model does
#: not fit the data (a wrong planes lag, kinematics or fixed coefficient), it is not noise.
RUNAWAY_FACTOR = 10.0
#: An estimate whose one-sigma standard error exceeds this share is reported as poorly
#: determined (kept, with a warning).
WARN_RELATIVE_STD_ERROR = 0.10
ESTIMATED = ("Zw", "Zq", "Mw", "Mq")
KINEMATICS = ("linear", "eq35")


class IdentificationError(CagetrackError):
    """Identification cannot be done on these data (the message says why)."""


class ModelMismatchError(IdentificationError):
    """The fitted model cannot describe the data (its estimates run away)."""


class IllConditionedError(IdentificationError):
    """The data do not excite the model: H (or the fit's Jacobian) is ill-conditioned."""


# --------------------------------------------------------------------------------------
# First principles (eq 44-47)


def plane_lift_N_per_rad(rho_kg_m3: float, U_m_s: float, fin_area_m2: float,
                         lift_slope_per_rad: float) -> float:
    """Lift of one plane per radian, ``Z_1plane = 1/2 rho U^2 A_fin C_L`` (eq 44), N/rad."""
    require_finite(rho_kg_m3=rho_kg_m3, U_m_s=U_m_s, fin_area_m2=fin_area_m2,
                   lift_slope_per_rad=lift_slope_per_rad)
    if rho_kg_m3 <= 0 or fin_area_m2 <= 0 or lift_slope_per_rad <= 0:
        raise OutOfRangeError("rho, fin area and lift slope must be positive")
    return 0.5 * rho_kg_m3 * U_m_s**2 * fin_area_m2 * lift_slope_per_rad


def zdpl_first_principles(rho_kg_m3: float, U_m_s: float, fin_area_m2: float, lift_slope_per_rad: float,
                          bow_effectiveness: float = 0.8) -> float:
    """Heave force of the planes per radian (eq 45), N/rad.

    Two stern and two bow planes move in opposite directions, the bow ones
    ``bow_effectiveness`` as effective: ``Zdpl = 2 Z1 - 2 (0.8 Z1) = 0.4 Z1``.
    """
    require_finite(bow_effectiveness=bow_effectiveness)
    z1 = plane_lift_N_per_rad(rho_kg_m3, U_m_s, fin_area_m2, lift_slope_per_rad)
    return 2.0 * z1 - 2.0 * bow_effectiveness * z1


def mdpl_first_principles(rho_kg_m3: float, U_m_s: float, fin_area_m2: float, lift_slope_per_rad: float,
                          arm_m: float, bow_effectiveness: float = 0.8) -> float:
    """Pitch moment of the planes per radian, magnitude (eq 47), N m/rad.

    ``M_1plane = Z_1plane L`` with ``L`` the fin's distance from the centre of rotation;
    bow and stern moments add: ``Mdpl = 2 M1 + 2 (0.8 M1) = 3.6 M1``. The sign in the model
    (ARIES: negative) follows the planes' sign convention and is the caller's to apply.
    """
    require_finite(arm_m=arm_m)
    if arm_m <= 0:
        raise OutOfRangeError(f"arm_m must be positive, got {arm_m}")
    m1 = plane_lift_N_per_rad(rho_kg_m3, U_m_s, fin_area_m2, lift_slope_per_rad) * arm_m
    return 2.0 * m1 + 2.0 * bow_effectiveness * m1


def mtheta_first_principles(mass_kg: float, zG_m: float, zB_m: float = 0.0, g_m_s2: float = 9.81) -> float:
    """Hydrostatic pitch stiffness ``Mtheta = zB B - zG W`` for a neutrally buoyant body, N m.

    ``zG_m`` is the centre of gravity's distance below the body centre, as a negative
    number when the thesis writes "0.5 in below" (``-0.5 in * 0.026 m/in``): ARIES -28.3.
    """
    require_finite(mass_kg=mass_kg, zG_m=zG_m, zB_m=zB_m, g_m_s2=g_m_s2)
    weight = mass_kg * g_m_s2
    return zB_m * weight + zG_m * weight


# --------------------------------------------------------------------------------------
# Logs


@dataclass(frozen=True)
class RunLog:
    """A logged run as the vehicle measured it; every array has shape (n,), SI units.

    ``planes_rad[k]`` is the planes command issued at ``t_s[k]`` (held over the step).
    """

    t_s: np.ndarray
    depth_m: np.ndarray
    pitch_rad: np.ndarray
    pitch_rate_rad_s: np.ndarray
    depth_rate_m_s: np.ndarray
    planes_rad: np.ndarray
    source: str = ""
    measured: bool = True

    def __post_init__(self) -> None:
        n = self.t_s.size
        for name in ("t_s", "depth_m", "pitch_rad", "pitch_rate_rad_s", "depth_rate_m_s", "planes_rad"):
            arr = getattr(self, name)
            if arr.shape != (n,):
                raise IdentificationError(f"{name} has shape {arr.shape}, expected ({n},)")
            bad = np.nonzero(~np.isfinite(arr))[0]
            if bad.size:
                raise NonFiniteInputError(
                    f"{self.source or 'log'}: {name} is not finite at sample {int(bad[0]) + 1} "
                    f"(t = {self.t_s[bad[0]] if np.isfinite(self.t_s[bad[0]]) else '?'} s); "
                    f"{bad.size} bad value(s)")
        if n < 20:
            raise IdentificationError(f"{self.source or 'log'}: only {n} samples; need at least 20")
        dt = np.diff(self.t_s)
        if np.any(dt <= 0):
            raise IdentificationError(f"{self.source or 'log'}: time stamps do not increase "
                                      f"(row {int(np.argmax(dt <= 0)) + 2})")
        if np.max(np.abs(dt - np.median(dt))) > 0.01 * np.median(dt):
            raise IdentificationError(f"{self.source or 'log'}: samples are not evenly spaced "
                                      f"(dt from {dt.min():.4g} to {dt.max():.4g} s)")

    @property
    def dt_s(self) -> float:
        """Sample time (median spacing)."""
        return float(np.median(np.diff(self.t_s)))


_TRUE_COLUMNS = ("depth_m", "pitch_rad", "pitch_rate_rad_s", "depth_rate_m_s")


def read_run_log(path: str | Path, use_measured: bool = True,
                 window_s: tuple[float | None, float | None] = (None, None)) -> RunLog:
    """Read a run: a trace CSV (``cagetrack sim --out``, the vehicle's own log of
    ``cagetrack agent --log``) or the ground station's ``.tlog``.

    A ``.tlog`` goes to :func:`read_tlog` (with ``window_s``, which lets it skip telemetry
    gaps outside the window; a CSV is read whole).

    Parameters
    ----------
    path : str or Path
    use_measured : bool
        Use the sensor columns (``meas_*``, with the scenario's noise) when the file has
        them; otherwise, or if False, the plant's true states.

    Raises
    ------
    CagetrackError
        Missing or unreadable file, missing columns, non-numeric or non-finite values.
    """
    p = Path(path)
    if not p.is_file():
        raise IdentificationError(f"run log not found: {p}")
    if p.suffix == ".tlog":
        return read_tlog(p, window_s=window_s)
    if p.suffix == ".bin":
        raise IdentificationError(f"{p}: dataflash .bin logs are not read; give a MAVLink .tlog or the "
                                  "trace CSV of `cagetrack sim SCENARIO --out trace.csv`")
    try:
        with open(p, newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                raise IdentificationError(f"{p}: empty file")
            measured = use_measured and all(f"meas_{c}" in header for c in _TRUE_COLUMNS)
            names = {"t_s": "t_s", "planes_rad": "planes_rad"}
            names.update({c: (f"meas_{c}" if measured else c) for c in _TRUE_COLUMNS})
            missing = [v for v in names.values() if v not in header]
            if missing:
                raise IdentificationError(f"{p}: missing column(s) {', '.join(missing)}")
            index = {key: header.index(col) for key, col in names.items()}
            values: dict[str, list[float]] = {key: [] for key in names}
            # stream the rows: hours of 8 Hz data would not fit as lists of strings
            for lineno, row in enumerate(reader, start=2):
                for key, j in index.items():
                    try:
                        values[key].append(float(row[j]))
                    except (IndexError, ValueError):
                        cell = row[j] if j < len(row) else "missing"
                        raise IdentificationError(
                            f"{p}: row {lineno} column {names[key]}: not a number ({cell!r})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise IdentificationError(f"cannot read run log {p}: {exc}") from exc
    if not values["t_s"]:
        raise IdentificationError(f"{p}: no data rows")
    cols = {key: np.asarray(v, dtype=float) for key, v in values.items()}
    return RunLog(source=str(p), measured=measured, **cols)


def read_tlog(path: str | Path, sysid: int = 1,
              window_s: tuple[float | None, float | None] = (None, None)) -> RunLog:
    """Read a run from a MAVLink telemetry log (``.tlog``, as MAVProxy or the ground station record).

    Standard messages from the vehicle ``sysid`` only, joined on their ``time_boot_ms``:
    ATTITUDE (``pitch`` rad, ``pitchspeed`` rad/s), LOCAL_POSITION_NED (``z`` depth m,
    ``vz`` depth rate m/s, NED so positive down), and the planes command from
    NAMED_VALUE_FLOAT ``PLANES`` (rad) or else SERVO_OUTPUT_RAW ``servo1_raw``
    (``(raw - 1500) / 500`` rad; 1 us steps, i.e. 0.002 rad resolution). These are
    measurements: what the vehicle's sensors read.

    A sample seen twice (the same ``time_boot_ms``) counts once. Telemetry lost on the
    link leaves gaps; the identification needs evenly spaced samples, so a log with gaps
    is refused, naming them and the longest unbroken stretch, unless ``window_s`` lies
    inside one unbroken stretch: then that whole stretch is returned (the whole of it, so
    that the planes lag of :func:`prepare` still starts before the window).

    Raises
    ------
    IdentificationError
        Unreadable file, no sample with all three quantities, or gaps across the window.
    """
    from pymavlink import mavutil

    from cagetrack.messages import servo_us_to_planes, text_of

    p = Path(path)
    if not p.is_file():
        raise IdentificationError(f"run log not found: {p}")
    att: dict[int, tuple[float, float]] = {}
    pos: dict[int, tuple[float, float]] = {}
    planes_nvf: dict[int, float] = {}
    planes_servo: dict[int, float] = {}
    try:
        conn = mavutil.mavlink_connection(str(p), dialect="common", robust_parsing=True)
        while True:
            m = conn.recv_match(blocking=False)
            if m is None:
                break
            if m.get_srcSystem() != sysid:
                continue
            kind = m.get_type()
            if kind == "ATTITUDE":
                att[int(m.time_boot_ms)] = (float(m.pitch), float(m.pitchspeed))
            elif kind == "LOCAL_POSITION_NED":
                pos[int(m.time_boot_ms)] = (float(m.z), float(m.vz))
            elif kind == "NAMED_VALUE_FLOAT":
                if text_of(m) == "PLANES":
                    planes_nvf[int(m.time_boot_ms)] = float(m.value)
            elif kind == "SERVO_OUTPUT_RAW":
                # used only when no NAMED_VALUE_FLOAT "PLANES" is logged
                planes_servo[int(round(m.time_usec / 1000.0))] = servo_us_to_planes(m.servo1_raw)
        conn.close()
    except (OSError, ValueError, struct_error) as exc:
        raise IdentificationError(f"cannot read MAVLink log {p}: {exc}") from exc
    planes = planes_nvf or planes_servo
    times = sorted(set(att) & set(pos) & set(planes))
    if not times:
        found = ", ".join(f"{k} {len(v)}" for k, v in (("ATTITUDE", att), ("LOCAL_POSITION_NED", pos),
                                                      ("planes", planes)))
        raise IdentificationError(f"{p}: no sample of vehicle {sysid} has attitude, depth and planes "
                                  f"together ({found} messages)")
    t = np.array(times, dtype=float) / 1000.0
    sel = _unbroken_stretch(t, window_s, p)
    times = [times[i] for i in np.nonzero(sel)[0]]
    t = t[sel]
    return RunLog(
        t_s=t,
        depth_m=np.array([pos[k][0] for k in times]),
        pitch_rad=np.array([att[k][0] for k in times]),
        pitch_rate_rad_s=np.array([att[k][1] for k in times]),
        depth_rate_m_s=np.array([pos[k][1] for k in times]),
        planes_rad=np.array([planes[k] for k in times]),
        source=str(p),
        measured=True,
    )


def _unbroken_stretch(t: np.ndarray, window_s: tuple[float | None, float | None], p: Path) -> np.ndarray:
    """Mask of the samples to keep: all of them, or the gap-free stretch holding the window."""
    if t.size < 3:
        return np.ones(t.size, dtype=bool)
    dt = np.diff(t)
    step = float(np.median(dt))
    gaps = np.nonzero(dt > 1.5 * step)[0]  # a gap after sample i
    if gaps.size == 0:
        return np.ones(t.size, dtype=bool)
    edges = np.concatenate([[0], gaps + 1, [t.size]])
    stretches = [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]  # [a, b)
    start = t[0] if window_s[0] is None else window_s[0]
    end = t[-1] if window_s[1] is None else window_s[1]
    tol = 0.5 * step
    for a, b in stretches:
        if start >= t[a] - tol and end <= t[b - 1] + tol:
            mask = np.zeros(t.size, dtype=bool)
            mask[a:b] = True
            return mask
    missing = int(round(float(np.sum(dt[gaps] / step - 1.0))))
    first = int(gaps[0])
    a, b = max(stretches, key=lambda s: t[s[1] - 1] - t[s[0]])
    raise IdentificationError(
        f"{p}: about {missing} telemetry sample(s) missing in {gaps.size} gap(s), the first between "
        f"t = {t[first]:g} and {t[first + 1]:g} s; the samples must be evenly spaced over the "
        f"window. Longest unbroken stretch: {t[a]:g} to {t[b - 1]:g} s (give it as the window, "
        f"e.g. --window {t[a] + 10.0:g}:{t[b - 1]:g})")


# --------------------------------------------------------------------------------------
# Preparation


def lag_planes(planes_rad: np.ndarray, tau: float | None = THESIS_LAG_TAU) -> np.ndarray:
    """Appendix C's planes lag ``lag(i) = (1 - tau) lag(i-1) + tau dsp(i-1)``, ``lag(0) = dsp(0)``.

    ``tau=None`` returns the commands unchanged (an actuator without lag).
    """
    dsp = np.asarray(planes_rad, dtype=float)
    if tau is None:
        return dsp.copy()
    require_finite(tau=tau)
    if not 0.0 < tau <= 1.0:
        raise OutOfRangeError(f"planes lag tau must be in (0, 1], got {tau}")
    if dsp.size == 0:
        return dsp.copy()
    # z(n) = lag(n+1) = (1 - tau) z(n-1) + tau dsp(n), started from lag(0) = dsp(0)
    z, _ = scipy.signal.lfilter([tau], [1.0, -(1.0 - tau)], dsp[:-1], zi=np.array([(1.0 - tau) * dsp[0]]))
    out = np.concatenate([dsp[:1], z])
    return out


def heave_from_depth_rate(depth_rate_m_s: np.ndarray, pitch_rad: np.ndarray, U_m_s: float,
                          kinematics: str = "linear") -> np.ndarray:
    """Heave velocity from depth rate and pitch, shape (n,).

    ``"linear"``: invert eq 36's ``zdot = w - U theta`` (the simulator's plant);
    ``"eq35"``: invert eq 35's ``zdot = w cos(theta) - U sin(theta)``.
    """
    zdot = np.asarray(depth_rate_m_s, dtype=float)
    theta = np.asarray(pitch_rad, dtype=float)
    if kinematics == "linear":
        return zdot + U_m_s * theta
    if kinematics == "eq35":
        return (zdot + U_m_s * np.sin(theta)) / np.cos(theta)
    raise OutOfRangeError(f"kinematics must be one of {', '.join(KINEMATICS)}, got {kinematics!r}")


@dataclass(frozen=True)
class IdentData:
    """Windowed, de-meaned identification signals, shape (n,) each.

    ``means`` holds what was subtracted (keys ``w, q, theta, depth_rate, planes``);
    ``depth_m`` is the measured depth, not de-meaned (for plots).
    """

    t_s: np.ndarray
    w: np.ndarray
    q: np.ndarray
    theta: np.ndarray
    depth_rate: np.ndarray
    planes: np.ndarray
    depth_m: np.ndarray
    dt_s: float
    U_m_s: float
    window_s: tuple[float, float]
    means: dict[str, float] = field(default_factory=dict)

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t_s.size)


def parse_window(text: str) -> tuple[float | None, float | None]:
    """``"START:END"`` (seconds; either side may be empty) to a pair."""
    if ":" not in text:
        raise OutOfRangeError(f"window {text!r} must be START:END in seconds, e.g. 20:300")
    a, b = text.split(":", 1)
    try:
        start = float(a) if a.strip() else None
        end = float(b) if b.strip() else None
    except ValueError:
        raise OutOfRangeError(f"window {text!r} must be START:END in seconds, e.g. 20:300") from None
    for v in (start, end):
        if v is not None:
            require_finite(window_s=v)
    return start, end


def prepare(log: RunLog, U_m_s: float, window_s: tuple[float | None, float | None] = (None, None),
            planes_lag_tau: float | None = THESIS_LAG_TAU, kinematics: str = "linear") -> IdentData:
    """Identification signals from a run log (IV.B.2, Appendix C).

    The lag runs over the whole log (so the window starts with the actuator's real state),
    then the window is cut and every signal de-meaned over it.

    Parameters
    ----------
    log : RunLog
    U_m_s : float
        Forward speed for the heave reconstruction.
    window_s : (float or None, float or None)
        Start and end time; None means the log's first or last sample.
    planes_lag_tau : float or None
    kinematics : {"linear", "eq35"}

    Raises
    ------
    OutOfRangeError
        If the window lies outside the log or holds fewer than 20 samples.
    """
    require_finite(U_m_s=U_m_s)
    t = log.t_s
    start = t[0] if window_s[0] is None else window_s[0]
    end = t[-1] if window_s[1] is None else window_s[1]
    if start >= end:
        raise OutOfRangeError(f"window {start:g}:{end:g} s is empty (start must be before end)")
    tol = 0.5 * log.dt_s
    if start < t[0] - tol or end > t[-1] + tol:
        raise OutOfRangeError(f"window {start:g}:{end:g} s lies outside the log ({t[0]:g} to {t[-1]:g} s)")
    sel = (t >= start - 1e-9) & (t <= end + 1e-9)
    if int(sel.sum()) < 20:
        raise OutOfRangeError(f"window {start:g}:{end:g} s holds {int(sel.sum())} samples; need at least 20")
    w = heave_from_depth_rate(log.depth_rate_m_s, log.pitch_rad, U_m_s, kinematics)
    lag = lag_planes(log.planes_rad, planes_lag_tau)
    raw = {"w": w[sel], "q": log.pitch_rate_rad_s[sel], "theta": log.pitch_rad[sel],
           "depth_rate": log.depth_rate_m_s[sel], "planes": lag[sel]}
    means = {k: float(np.mean(v)) for k, v in raw.items()}
    return IdentData(
        t_s=t[sel].copy(), w=raw["w"] - means["w"], q=raw["q"] - means["q"],
        theta=raw["theta"] - means["theta"], depth_rate=raw["depth_rate"] - means["depth_rate"],
        planes=raw["planes"] - means["planes"],
        depth_m=log.depth_m[sel].copy(), dt_s=log.dt_s, U_m_s=float(U_m_s),
        window_s=(float(t[sel][0]), float(t[sel][-1])), means=means,
    )


# --------------------------------------------------------------------------------------
# The literal thesis regression (eq 46, 49)


@dataclass(frozen=True)
class RegressionFit:
    """One least-squares fit ``y = H Theta``.

    Attributes
    ----------
    theta_hat : ndarray, shape (2,)
    cond_H : float
        2-norm condition number of H (Appendix C prints ``cond(H'H) = cond_H**2``).
    rel_error_pct : float
        ``sqrt(J) / std(y) * 100`` with ``J`` the mean square residual (Appendix C).
    n : int
        Rows of H.
    """

    theta_hat: np.ndarray
    cond_H: float
    rel_error_pct: float
    n: int

    @property
    def cond_HtH(self) -> float:
        """cond(H'H), the figure Appendix C computes."""
        return self.cond_H**2


def _lstsq(y: np.ndarray, H: np.ndarray, what: str) -> RegressionFit:
    scale = np.linalg.norm(H, axis=0)
    if np.any(scale == 0.0):
        raise IllConditionedError(
            f"{what}: H is ill-conditioned (a regressor is identically zero after de-meaning): "
            "the run does not excite the model; fly depth changes (scenarios/ident-excitation.toml)")
    theta, _, rank, sv = np.linalg.lstsq(H, y, rcond=None)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    if rank < H.shape[1] or cond > COND_LIMIT:
        raise IllConditionedError(
            f"{what}: H is ill-conditioned (cond {cond:.3g}, rank {rank} of {H.shape[1]}): the run does "
            "not excite the model; fly depth changes (scenarios/ident-excitation.toml)")
    resid = y - H @ theta
    J = float(np.mean(resid**2))
    sd = float(np.std(y))
    rel = math.sqrt(J) / sd * 100.0 if sd > 0 else math.inf
    return RegressionFit(theta_hat=theta, cond_H=cond, rel_error_pct=rel, n=int(y.size))


@dataclass(frozen=True)
class ThesisFit:
    """Result of eq 46 and eq 49 (thesis method).

    Attributes
    ----------
    Zw, Zq, Mw, Mq : float
        Estimates via eq 41/42 and their pitch equivalents (SI).
    heave, pitch : RegressionFit
    """

    Zw: float
    Zq: float
    Mw: float
    Mq: float
    heave: RegressionFit
    pitch: RegressionFit

    def estimates(self) -> dict[str, float]:
        """The four estimates by name."""
        return {"Zw": self.Zw, "Zq": self.Zq, "Mw": self.Mw, "Mq": self.Mq}


def fit_thesis(data: IdentData, base: VehicleCoefficients) -> ThesisFit:
    """Eq 46 and eq 49 as Appendix C codes them, solved by ``numpy.linalg.lstsq``.

    Heave: ``y = w(t+1) - Zdpl dt/Mtotw delta(t)``, ``H = [w q]``,
    ``Zw = (Theta1 - 1) Mtotw/dt``, ``Zq = Theta2 Mtotw/dt - m U`` (eq 41/42).
    Pitch: ``y = q(t+1) - Mtheta dt/Mtotp theta(t) - Mdpl dt/Mtotp delta(t)``, ``H = [w q]``,
    ``Mw = Theta1 Mtotp/dt``, ``Mq = (Theta2 - 1) Mtotp/dt``.
    ``m, Zw_dot, Iyy, Mq_dot, Zdpl, Mdpl, Mtheta`` come from ``base``; ``U`` from the data.

    Raises
    ------
    IllConditionedError
        If H is rank-deficient or its condition number exceeds :data:`COND_LIMIT`.
    """
    dt, U = data.dt_s, data.U_m_s
    mtot_w = base.m - base.Zw_dot
    mtot_p = base.Iyy - base.Mq_dot
    H = np.column_stack([data.w[:-1], data.q[:-1]])
    yw = data.w[1:] - base.Zdpl * dt / mtot_w * data.planes[:-1]
    heave = _lstsq(yw, H, "heave fit (eq 46)")
    yp = data.q[1:] - base.Mtheta * dt / mtot_p * data.theta[:-1] - base.Mdpl * dt / mtot_p * data.planes[:-1]
    pitch = _lstsq(yp, H, "pitch fit (eq 49)")
    return ThesisFit(
        Zw=(heave.theta_hat[0] - 1.0) * mtot_w / dt,
        Zq=heave.theta_hat[1] * mtot_w / dt - base.m * U,
        Mw=pitch.theta_hat[0] * mtot_p / dt,
        Mq=(pitch.theta_hat[1] - 1.0) * mtot_p / dt,
        heave=heave,
        pitch=pitch,
    )


# --------------------------------------------------------------------------------------
# Output error on the exact (ZOH) model with the cross terms


def _continuous(base: VehicleCoefficients, p: np.ndarray, U: float) -> tuple[np.ndarray, np.ndarray]:
    """``M^-1 A`` and ``M^-1 B`` of eq 36, states (w, q, theta, z), for p = (Zw, Zq, Mw, Mq).

    Inputs: the planes, then four constants (heave force, pitch moment, pitch-rate offset,
    depth-rate offset) that stand for what de-meaning leaves in the equations; they are
    fitted, not known.
    """
    M, A, B = mass_matrices(base.replace(U=U, **dict(zip(ESTIMATED, map(float, p), strict=True))))
    return np.linalg.solve(M, A), np.linalg.solve(M, np.hstack([B, np.eye(4)]))


def _zoh(As: np.ndarray, Bs: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = Bs.shape
    big = np.zeros((n + m, n + m))
    big[:n, :n] = As * dt
    big[:n, n:] = Bs * dt
    e = scipy.linalg.expm(big)
    return e[:n, :n], e[:n, n:]


def simulate_states(Ad: np.ndarray, Bd: np.ndarray, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``x(k+1) = Ad x(k) + Bd u(k)`` from ``x0``; returns shape (n_steps, n_states).

    Parameters
    ----------
    Ad : ndarray, shape (n, n)
    Bd : ndarray, shape (n, m)
    x0 : ndarray, shape (n,)
    u : ndarray, shape (n_steps, m)
    """
    steps = u.shape[0]
    lam, V = np.linalg.eig(Ad)
    if np.linalg.cond(V) < 1e8:
        # modal form: each mode is a first-order recursion, run by lfilter
        Vinv = np.linalg.inv(V)
        g = (Vinv @ (Bd @ u.T)).T  # (steps, n)
        xi0 = Vinv @ x0
        X = np.empty((steps, lam.size), dtype=complex)
        k = np.arange(steps)
        for i, li in enumerate(lam):
            forced = scipy.signal.lfilter([0.0, 1.0], [1.0, -li], g[:, i])
            X[:, i] = forced + xi0[i] * li**k
        return np.real(X @ V.T)
    out = np.empty((steps, x0.size))
    x = x0.astype(float).copy()
    for i in range(steps):
        out[i] = x
        x = Ad @ x + Bd @ u[i]
    return out


def _central_jacobian(fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray) -> np.ndarray:
    """d fun / d x by central differences, shape (len(fun(x)), len(x))."""
    cols = []
    for i in range(x.size):
        h = 1e-6 * max(abs(float(x[i])), 1.0)
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        cols.append((fun(xp) - fun(xm)) / (2.0 * h))
    return np.column_stack(cols)


@dataclass(frozen=True)
class OutputErrorFit:
    """Result of :func:`fit_output_error`.

    Attributes
    ----------
    Zw, Zq, Mw, Mq : float
        Estimates (SI).
    std_error : dict of str to float
        One-sigma standard errors of the four estimates (from the Jacobian).
    cond_J : float
        Condition number of the weighted Jacobian with columns scaled to unit norm.
    rel_error_pct : dict of str to float
        Per fitted channel (``depth_rate, q, theta`` and, when fitted, ``depth``):
        ``sqrt(mean(residual^2)) / std(measured) * 100``, Appendix C's definition applied
        to the simulated outputs.
    modelled : ndarray, shape (n, 4)
        Simulated (w, q, theta, z), de-meaned like the data.
    nfev : int
    poorly_determined : tuple of str
        Estimates whose standard error exceeds :data:`WARN_RELATIVE_STD_ERROR` of their value.
    """

    Zw: float
    Zq: float
    Mw: float
    Mq: float
    std_error: dict[str, float]
    cond_J: float
    rel_error_pct: dict[str, float]
    modelled: np.ndarray
    nfev: int
    poorly_determined: tuple[str, ...] = ()

    def estimates(self) -> dict[str, float]:
        """The four estimates by name."""
        return {"Zw": self.Zw, "Zq": self.Zq, "Mw": self.Mw, "Mq": self.Mq}


def fit_output_error(data: IdentData, base: VehicleCoefficients,
                     initial: dict[str, float] | None = None, use_depth: bool = True,
                     max_rel_std_error: float = MAX_RELATIVE_STD_ERROR) -> OutputErrorFit:
    """Fit Zw, Zq, Mw, Mq with the exact ZOH model of eq 36 (cross terms known).

    The model is simulated from the (lagged, de-meaned) planes and fitted to the measured
    depth rate (modelled as ``w - U theta``, eq 36), pitch rate, pitch and depth with
    ``scipy.optimize.least_squares``. Besides the four parameters the fit estimates the
    initial state (4) and four constant inputs (what de-meaning leaves in the equations).
    Each channel is weighted by the inverse of its residual spread (first by the measured
    spread), which is maximum likelihood for independent white sensor noise.

    Depth matters for Mw. Heave is slaved to pitch rate (``Zdpl`` is small), so in the
    rate channels ``Mw w`` looks almost like a 2 % change of ``Mq q``. Depth integrates
    ``w - U theta``: the slow part of the planes' effect on the depth rate, where
    ``Mw w`` shifts the pitch the planes hold against the small ``Mtheta``, builds up in
    depth over tens of seconds. With Appendix A noise this cuts Mw's standard error about
    3.5 times (Mq's 5, Zw's and Zq's 2; docs/ident.md). The fit first runs without depth (a
    nearby start), then with it.

    Parameters
    ----------
    data : IdentData
    base : VehicleCoefficients
        Fixed values: ``m, Zw_dot, Zq_dot, Iyy, Mq_dot, Mw_dot, Zdpl, Mdpl, Mtheta``; its
        ``Zw, Zq, Mw, Mq`` seed the iteration unless ``initial`` is given.
    initial : dict, optional
        Starting values for some of Zw, Zq, Mw, Mq.
    use_depth : bool
        Fit the depth channel too (default); False fits the rates and pitch only.
    max_rel_std_error : float
        The refusal threshold (default :data:`MAX_RELATIVE_STD_ERROR`); ``inf`` measures
        without refusing (the noise benchmark).

    Raises
    ------
    ModelMismatchError
        If an estimate ends more than :data:`RUNAWAY_FACTOR` times its starting value.
    IllConditionedError
        If the Jacobian is rank-deficient, its condition exceeds :data:`COND_LIMIT`, or an
        estimate's standard error exceeds :data:`MAX_RELATIVE_STD_ERROR` of the smaller of
        its value and its base value.
    """
    U, dt = data.U_m_s, data.dt_s
    p0 = np.array([(initial or {}).get(k, getattr(base, k)) for k in ESTIMATED], dtype=float)
    pscale = np.maximum(np.abs(p0), 1.0)
    depth = data.depth_m - np.mean(data.depth_m)
    # Fitted channels: the sensors' own, whose noises are independent (the derived w
    # carries the pitch noise too).
    Y = np.column_stack([data.depth_rate, data.q, data.theta, depth])
    S = np.column_stack([data.w, data.q, data.theta, depth])
    u = np.column_stack([data.planes, np.ones((data.n, 4))])
    if np.all(Y[:, :3] == 0.0):
        raise IllConditionedError(
            "output-error fit: the measured states are constant; H is ill-conditioned and the run "
            "does not excite the model; fly depth changes (scenarios/ident-excitation.toml)")
    sstd = np.maximum(np.std(S, axis=0), 1e-12)
    ystd = np.maximum(np.std(Y, axis=0), 1e-12)
    n_par = 4 + 4 + 4

    def states(x: np.ndarray) -> np.ndarray:
        p = x[:4] * pscale
        As, Bs = _continuous(base, p, U)
        Ad, Bd = _zoh(As, Bs, dt)
        Bd = Bd.copy()
        Bd[:, 1:] *= x[8:12]
        return simulate_states(Ad, Bd, x[4:8] * sstd, u)

    def outputs(xs: np.ndarray) -> np.ndarray:
        return np.column_stack([xs[:, 0] - U * xs[:, 2], xs[:, 1], xs[:, 2], xs[:, 3]])

    def sim(x: np.ndarray) -> np.ndarray:
        return outputs(states(x))

    weights = 1.0 / ystd

    def residual(x: np.ndarray) -> np.ndarray:
        # a trial step may make the model unstable; a big finite misfit sends it back
        with np.errstate(over="ignore", invalid="ignore"):
            r = ((sim(x) - Y) * weights).ravel()
        return np.clip(np.nan_to_num(r, nan=1e6, posinf=1e6, neginf=-1e6), -1e6, 1e6)

    def solve(x_start: np.ndarray) -> scipy.optimize.OptimizeResult:
        return scipy.optimize.least_squares(residual, x_start, x_scale="jac", method="trf",
                                            xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=400)

    def reweight(x: np.ndarray, depth_on: bool) -> np.ndarray:
        spread = np.std(sim(x) - Y, axis=0)
        w = 1.0 / np.maximum(spread, 1e-6 * ystd)
        if not depth_on:
            w[3] = 0.0
        return w

    x0 = np.concatenate([p0 / pscale, S[0] / sstd, np.zeros(4)])
    nfev = 0
    # Stage 1, rates and pitch: the depth residual grows with any error in the slow
    # dynamics, so a far start is brought near on the channels that do not integrate.
    weights[3] = 0.0
    for _ in range(2):
        sol = solve(x0)
        nfev += int(sol.nfev)
        x0 = sol.x
        weights = reweight(x0, depth_on=False)
    if use_depth:
        # the initial depth was not fitted in stage 1: start it from the measurement
        x0[7] = S[0, 3] / sstd[3]
        weights = reweight(x0, depth_on=True)
        for _ in range(2):
            sol = solve(x0)
            nfev += int(sol.nfev)
            x0 = sol.x
            weights = reweight(x0, depth_on=True)
    sol = solve(x0)
    nfev += int(sol.nfev)
    x = sol.x
    p = x[:4] * pscale
    modelled_states = states(x)
    modelled = outputs(modelled_states)
    # Central differences for the covariance: least_squares' forward-difference Jacobian
    # is good enough to step with, but the weakly determined direction (Mw against Mq)
    # makes the covariance sensitive to its 1e-4 relative errors.
    J = _central_jacobian(residual, x)
    if not use_depth:
        J = np.delete(J, [7, 11], axis=1)  # initial depth and depth-rate offset: no effect
    col = np.linalg.norm(J, axis=0)
    if np.any(col == 0):
        raise IllConditionedError("output-error fit: a parameter has no effect on the outputs; "
                                  "H is ill-conditioned: the run does not excite the model")
    runaway = [f"{k} {v:.4g} (start {v0:.4g})" for k, v, v0 in zip(ESTIMATED, p, p0, strict=True)
               if abs(v) > RUNAWAY_FACTOR * abs(v0)]
    if runaway:
        detail = ", ".join(runaway)
        raise ModelMismatchError(
            f"output-error fit: the model does not fit the data, the estimates ran away: {detail}; "
            "check the planes lag (--planes-lag), the kinematics, the window and the fixed "
            "coefficients (--coeffs)")
    _, sv, Vt = np.linalg.svd(J / col, full_matrices=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    n_used = 4 if use_depth else 3
    dof = max(data.n * n_used - (n_par if use_depth else n_par - 2), 1)
    # weights are 1 / residual spread, so sum(fun^2) / dof is close to 1; kept for honesty
    s2 = float(np.sum(sol.fun**2)) / dof
    if not (math.isfinite(cond) and cond < COND_LIMIT):
        raise IllConditionedError(
            f"output-error fit: the Jacobian is ill-conditioned (cond {cond:.3g}): the run does not "
            "excite the model; fly depth changes (scenarios/ident-excitation.toml)")
    # from the SVD of the column-scaled J: forming J'J would square a condition number of
    # 1e5 and a pseudo-inverse would then drop the weak direction
    cov = (Vt.T / sv**2) @ Vt / np.outer(col, col) * s2
    std_error = {name: float(math.sqrt(max(cov[i, i], 0.0)) * pscale[i]) for i, name in enumerate(ESTIMATED)}
    size = {k: max(min(abs(v), abs(v0)), 1e-12) for k, v, v0 in zip(ESTIMATED, p, p0, strict=True)}
    loose = {k: std_error[k] / size[k] for k in ESTIMATED
             if std_error[k] > max_rel_std_error * size[k]}
    if loose:
        detail = ", ".join(f"{k} +-{100 * r:.0f} %" for k, r in loose.items())
        raise IllConditionedError(
            f"output-error fit is ill-conditioned: the data do not determine {detail} (one sigma); "
            "the run does not excite the model above the sensor noise; fly depth changes "
            "(scenarios/ident-excitation.toml) or a longer window")
    resid = modelled - Y
    names = ("depth_rate", "q", "theta", "depth")[:n_used]
    rel = {name: float(np.sqrt(np.mean(resid[:, i] ** 2)) / np.std(Y[:, i]) * 100.0)
           for i, name in enumerate(names)}
    return OutputErrorFit(Zw=float(p[0]), Zq=float(p[1]), Mw=float(p[2]), Mq=float(p[3]),
                          std_error=std_error, cond_J=cond, rel_error_pct=rel, modelled=modelled_states,
                          nfev=nfev, poorly_determined=tuple(
                              k for k, v in zip(ESTIMATED, p, strict=True)
                              if std_error[k] > WARN_RELATIVE_STD_ERROR * abs(v)))


# --------------------------------------------------------------------------------------
# Putting it together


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
        As, Bs = _continuous(c, np.array([c.Zw, c.Zq, c.Mw, c.Mq]), d.U_m_s)
        Ad, Bd = _zoh(As[:3, :3], Bs[:3, :1], d.dt_s)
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
