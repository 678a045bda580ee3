"""Vehicle coefficients and the linear vertical-plane models built from them.

The full model is eq 36 of Keller 2002, ``M xdot = A x + B delta`` with states
``x = (w, q, theta, z)``: heave velocity (m/s), pitch rate (rad/s), pitch (rad) and depth
(m, positive down). ``As = M^-1 A`` and ``Bs = M^-1 B`` are eq 51/52. The design model
(eq 53/54) drops heave: states ``(q, theta, z)``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import control as ct
import numpy as np

from cagetrack.errors import CagetrackError, OutOfRangeError, require_finite

DATA_DIR = Path(__file__).parent / "data"

FULL_STATES = ("w_m_s", "q_rad_s", "theta_rad", "z_m")
DESIGN_STATES = ("q_rad_s", "theta_rad", "z_m")


@dataclass(frozen=True)
class VehicleCoefficients:
    """Hydrodynamic and rigid-body coefficients of the vertical plane, SI units.

    Attributes follow the thesis symbols: ``U`` (m/s), ``L`` (m), ``rho`` (kg/m^3),
    ``m`` (kg), ``Iyy`` (kg m^2), added masses ``Zw_dot`` (kg), ``Zq_dot`` (kg m),
    ``Mw_dot`` (kg m), ``Mq_dot`` (kg m^2), damping ``Zw`` (N s/m), ``Zq`` (N s),
    ``Mw`` (N s), ``Mq`` (N m s), hydrostatic ``Mtheta`` (N m), plane effectiveness
    ``Zdpl`` (N/rad), ``Mdpl`` (N m/rad), and the planes limit (rad).
    """

    name: str
    U: float
    L: float
    rho: float
    m: float
    Iyy: float
    Zw_dot: float
    Zq_dot: float
    Mw_dot: float
    Mq_dot: float
    Zw: float
    Zq: float
    Zdpl: float
    Mw: float
    Mq: float
    Mtheta: float
    Mdpl: float
    planes_limit_rad: float = 0.4

    def __post_init__(self) -> None:
        numbers = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "name"}
        require_finite(**numbers)
        for positive in ("U", "L", "rho", "m", "Iyy", "planes_limit_rad"):
            if numbers[positive] <= 0:
                raise OutOfRangeError(f"{positive} must be positive, got {numbers[positive]}")
        if self.m - self.Zw_dot <= 0 or self.Iyy - self.Mq_dot <= 0:
            raise OutOfRangeError("total mass m - Zw_dot and inertia Iyy - Mq_dot must be positive")

    def replace(self, **changes: float | str) -> VehicleCoefficients:
        """Return a copy with some coefficients changed (validated again)."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def as_dict(self) -> dict[str, float | str]:
        """All fields as a plain dict (the coefficients file's ``[coefficients]`` table)."""
        return dataclasses.asdict(self)


_REQUIRED = ("U", "L", "rho", "m", "Iyy", "Zw_dot", "Mq_dot", "Zw", "Zq", "Zdpl", "Mw", "Mq", "Mtheta", "Mdpl")


def load_coefficients(source: str | Path = "aries") -> VehicleCoefficients:
    """Read a vehicle coefficients TOML file.

    Parameters
    ----------
    source : str or Path
        A bundled name (``"aries"``) or a path to a TOML file with a ``[coefficients]``
        table (SI units) and optional ``[vehicle]`` and ``[limits]`` tables. The added-mass
        cross terms may be given as ``Zq_dot``/``Mw_dot`` (kg m) or non-dimensionally as
        ``Zq_dot_nd``/``Mw_dot_nd``, scaled by ``(rho/2) L^4``.

    Returns
    -------
    VehicleCoefficients

    Raises
    ------
    CagetrackError
        If the file is missing, unreadable, or lacks a coefficient.
    """
    path = Path(source)
    if not path.suffix and not path.exists():
        path = DATA_DIR / f"{source}.toml"
    if not path.is_file():
        raise CagetrackError(f"vehicle coefficients file not found: {path}")
    try:
        doc = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise CagetrackError(f"cannot read vehicle coefficients {path}: {exc}") from exc
    coeffs = dict(doc.get("coefficients", {}))
    missing = [k for k in _REQUIRED if k not in coeffs]
    if missing:
        raise CagetrackError(f"{path}: [coefficients] lacks {', '.join(missing)}")
    scale = coeffs["rho"] / 2.0 * coeffs["L"] ** 4
    for name in ("Zq_dot", "Mw_dot"):
        if name not in coeffs:
            if f"{name}_nd" not in coeffs:
                raise CagetrackError(f"{path}: give {name} or {name}_nd")
            coeffs[name] = coeffs[f"{name}_nd"] * scale
        coeffs.pop(f"{name}_nd", None)
    limits = doc.get("limits", {})
    name = doc.get("vehicle", {}).get("name", path.stem)
    known = {f.name for f in dataclasses.fields(VehicleCoefficients)}
    unknown = set(coeffs) - known
    if unknown:
        raise CagetrackError(f"{path}: unknown coefficients {', '.join(sorted(unknown))}")
    try:
        return VehicleCoefficients(
            name=str(name), planes_limit_rad=float(limits.get("planes_limit_rad", 0.4)), **coeffs
        )
    except TypeError as exc:
        raise CagetrackError(f"{path}: {exc}") from exc


def save_coefficients(coeffs: VehicleCoefficients, path: str | Path, source: str = "") -> None:
    """Write coefficients in the format :func:`load_coefficients` reads."""
    lines = ["[vehicle]", f'name = "{coeffs.name}"']
    if source:
        lines.append(f'source = "{source}"')
    lines += ["", "[coefficients]"]
    for f in dataclasses.fields(coeffs):
        if f.name in ("name", "planes_limit_rad"):
            continue
        lines.append(f"{f.name} = {float(getattr(coeffs, f.name))!r}")
    lines += ["", "[limits]", f"planes_limit_rad = {coeffs.planes_limit_rad!r}", ""]
    Path(path).write_text("\n".join(lines))


@dataclass(frozen=True)
class LinearModel:
    """A continuous linear model ``xdot = A x + B u``, output ``y = C x``.

    Attributes
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, 1)
    C : ndarray, shape (1, n)
        Selects depth.
    states : tuple of str, length n
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    states: tuple[str, ...]

    def ss(self) -> ct.StateSpace:
        """The model as a python-control state-space system (planes in, depth out)."""
        return ct.ss(self.A, self.B, self.C, 0.0)

    def discretize(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Zero-order-hold discretisation with python-control's ``c2d``.

        Returns
        -------
        Ad : ndarray, shape (n, n)
        Bd : ndarray, shape (n, 1)
        """
        require_finite(dt_s=dt_s)
        if dt_s <= 0:
            raise OutOfRangeError(f"dt_s must be positive, got {dt_s}")
        sysd = ct.c2d(self.ss(), dt_s, method="zoh")
        return np.asarray(sysd.A), np.asarray(sysd.B)


@dataclass(frozen=True)
class CoefficientRows:
    """The coefficients of eq 36 for m vehicles at once, each an ndarray of shape (m,) (the fields of
    :data:`MODEL_FIELDS`, the units of :class:`VehicleCoefficients`); checked as it is (finite, positive speed,
    total mass and inertia).

    :func:`mass_matrices`, :func:`full_matrices` and :func:`bias_input_matrix` take it where they take one
    :class:`VehicleCoefficients` and give stacks of shape (m, ...).
    """

    U: np.ndarray
    m: np.ndarray
    Iyy: np.ndarray
    Zw_dot: np.ndarray
    Zq_dot: np.ndarray
    Mw_dot: np.ndarray
    Mq_dot: np.ndarray
    Zw: np.ndarray
    Zq: np.ndarray
    Zdpl: np.ndarray
    Mw: np.ndarray
    Mq: np.ndarray
    Mtheta: np.ndarray
    Mdpl: np.ndarray

    def __post_init__(self) -> None:
        rows = {f: np.asarray(getattr(self, f), dtype=float) for f in MODEL_FIELDS}
        shapes = {a.shape for a in rows.values()}
        if len(shapes) != 1 or len(next(iter(shapes))) != 1:
            raise OutOfRangeError(f"coefficient rows must all be of one shape (m,), got {sorted(shapes)}")
        for f, a in rows.items():
            if not np.all(np.isfinite(a)):
                raise OutOfRangeError(f"{f}: non-finite in rows {np.flatnonzero(~np.isfinite(a)).tolist()[:5]}")
            object.__setattr__(self, f, a)
        if np.any(rows["U"] <= 0) or np.any(rows["m"] <= 0) or np.any(rows["Iyy"] <= 0):
            raise OutOfRangeError("U, m and Iyy must be positive in every row")
        if np.any(rows["m"] - rows["Zw_dot"] <= 0) or np.any(rows["Iyy"] - rows["Mq_dot"] <= 0):
            raise OutOfRangeError("total mass m - Zw_dot and inertia Iyy - Mq_dot must be positive in every row")

    @classmethod
    def scaled(cls, base: VehicleCoefficients, factors: dict[str, np.ndarray], rows: int) -> CoefficientRows:
        """``rows`` copies of ``base`` with each named coefficient times its factor (shape (rows,))."""
        unknown = set(factors) - set(MODEL_FIELDS)
        if unknown:
            raise OutOfRangeError(f"cannot scale {', '.join(sorted(unknown))}: not a coefficient of eq 36")
        return cls(**{f: getattr(base, f) * np.asarray(factors[f], dtype=float) if f in factors
                      else np.full(rows, float(getattr(base, f))) for f in MODEL_FIELDS})


#: The coefficients eq 36 is built from: :class:`CoefficientRows`'s fields.
MODEL_FIELDS = tuple(f.name for f in dataclasses.fields(CoefficientRows))


def mass_matrices(c: VehicleCoefficients | CoefficientRows) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M, A and B of eq 36 (as coded in Appendix D), states (w, q, theta, z).

    One vehicle (:class:`VehicleCoefficients`, floats) or m (:class:`CoefficientRows`, shape (m,) each): the same
    entries, computed by the same operations, so a row of the stack is that vehicle's matrices bit for bit.

    Returns
    -------
    M : ndarray, shape (4, 4) or (m, 4, 4)
    A : ndarray, shape (4, 4) or (m, 4, 4)
    B : ndarray, shape (4, 1) or (m, 4, 1)
    """
    lead = np.shape(c.m)
    M = np.zeros((*lead, 4, 4))
    A = np.zeros((*lead, 4, 4))
    B = np.zeros((*lead, 4, 1))
    M[..., 0, 0], M[..., 0, 1] = c.m - c.Zw_dot, -c.Zq_dot
    M[..., 1, 0], M[..., 1, 1] = -c.Mw_dot, c.Iyy - c.Mq_dot
    M[..., 2, 2] = M[..., 3, 3] = 1.0
    A[..., 0, 0], A[..., 0, 1] = c.Zw, c.m * c.U + c.Zq
    A[..., 1, 0], A[..., 1, 1], A[..., 1, 2] = c.Mw, c.Mq, c.Mtheta
    A[..., 2, 1] = 1.0
    A[..., 3, 0], A[..., 3, 2] = 1.0, -c.U
    B[..., 0, 0], B[..., 1, 0] = c.Zdpl, c.Mdpl
    return M, A, B


def full_matrices(c: VehicleCoefficients | CoefficientRows) -> tuple[np.ndarray, np.ndarray]:
    """As = M^-1 A, Bs = M^-1 B (eq 51/52), states (w, q, theta, z): shapes (4, 4), (4, 1) for one vehicle,
    (m, 4, 4), (m, 4, 1) for :class:`CoefficientRows` (numpy's solve takes a stack matrix by matrix)."""
    M, A, B = mass_matrices(c)
    return np.linalg.solve(M, A), np.linalg.solve(M, B)


def full_model(c: VehicleCoefficients) -> LinearModel:
    """As = M^-1 A, Bs = M^-1 B (eq 51/52), states (w, q, theta, z)."""
    As, Bs = full_matrices(c)
    return LinearModel(A=As, B=Bs, C=np.array([[0.0, 0.0, 0.0, 1.0]]), states=FULL_STATES)


def bias_input_matrix(c: VehicleCoefficients | CoefficientRows) -> np.ndarray:
    """``M^-1 [e1 e2]``: the state derivative per newton of heave force and per N m of pitch moment.

    A steady buoyancy error or trim moment enters eq 36 as a force beside ``B delta``; the truth plant,
    the vehicle's estimator and law and the oracle all take it from here.

    Returns
    -------
    ndarray, shape (4, 2) (or (m, 4, 2) for :class:`CoefficientRows`)
        Columns: heave force (N, positive down), pitch moment (N m, positive nose up).
    """
    M, _, _ = mass_matrices(c)
    return np.asarray(np.linalg.solve(M, np.broadcast_to(np.eye(4)[:, :2], (*M.shape[:-2], 4, 2))))


def check_planes_lag(planes_lag_tau: float | None) -> float | None:
    """Appendix C's planes lag, ``applied += tau (command - applied)`` per step: None (no lag) or in (0, 1].

    Raises
    ------
    NonFiniteInputError, OutOfRangeError
    """
    if planes_lag_tau is not None:
        require_finite(planes_lag_tau=planes_lag_tau)
        if not 0.0 < planes_lag_tau <= 1.0:
            raise OutOfRangeError(f"planes_lag_tau must be in (0, 1], got {planes_lag_tau}")
    return planes_lag_tau


def design_model(c: VehicleCoefficients) -> LinearModel:
    """The heave-free design model Asm, Bsm (eq 53/54), states (q, theta, z)."""
    inertia = c.Iyy - c.Mq_dot
    A = np.array(
        [
            [c.Mq / inertia, c.Mtheta / inertia, 0.0],
            [1.0, 0.0, 0.0],
            [0.0, -c.U, 0.0],
        ]
    )
    B = np.array([[c.Mdpl / inertia], [0.0], [0.0]])
    return LinearModel(A=A, B=B, C=np.array([[0.0, 0.0, 1.0]]), states=DESIGN_STATES)


def planes_to_depth_gain(model: LinearModel, period_s: float) -> float:
    """|G(j 2 pi / T)|: depth amplitude (m) per radian of planes at period ``period_s``."""
    require_finite(period_s=period_s)
    if period_s <= 0:
        raise OutOfRangeError(f"period_s must be positive, got {period_s}")
    omega = 2.0 * math.pi / period_s
    return float(abs(model.ss()(1j * omega)))
