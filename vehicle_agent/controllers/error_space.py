"""Error-space tracking controller (Keller 2002, section III.B, IV.C, Appendix D/E).

Design: the cage is modelled as ``xr' = Ar xr`` with ``Ar = [[0, 1], [-w^2, 0]]``; the
compensator ``xc' = Ar xc + Br e`` (``Br = [0, 1]'``) is stacked on the design model to
give ``E = [[Ar, Br Csm], [0, Asm]]``, ``F = [0; 0; Bsm]``; K places eig(E - F K).

Runtime (Appendix E, mode 2): ``e = depth - command``; the compensator, realised in
observable form with ``ucomp = xcom1``, is the transfer function ``-(K1 + K2 s)/(s^2+w^2)``
from e, i.e. ``Ec = Ar``, ``Fc = [-K2, -K1]'``, discretised by ZOH (c2d);
``ufb = -K3 q - K4 theta - K5 e``; planes = sat(ucomp + ufb).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control as ct
import numpy as np

from cagetrack.errors import DesignError, OutOfRangeError, require_finite, require_finite_array
from cagetrack.vehicle import LinearModel

#: The thesis's two pole sets, as Appendix D writes them (scaled base sets), rad/s.
POLE_SETS: dict[str, tuple[complex, ...]] = {
    # IV.C.3: tracking, for a vehicle started near the cage depth.
    "tracking": tuple(1.1 * p for p in (-0.40, -0.42, -0.43, -0.44, -0.45)),
    # V.A / Figure 13: damped, for large initial depth errors.
    "damped": tuple(
        0.8 * p for p in (-0.40, -0.323 + 0.235j, -0.323 - 0.235j, -0.123 + 0.38j, -0.123 - 0.38j)
    ),
}


def resolve_poles(poles: str | tuple[complex, ...] | list[complex] | np.ndarray) -> np.ndarray:
    """A pole set by name (``"tracking"``, ``"damped"``) or as numbers, shape (5,)."""
    if isinstance(poles, str):
        try:
            return np.array(POLE_SETS[poles], dtype=complex)
        except KeyError:
            raise DesignError(f"unknown pole set {poles!r}; known: {', '.join(POLE_SETS)}") from None
    return np.asarray(require_finite_array("poles", poles), dtype=complex)


@dataclass(frozen=True)
class ErrorSpaceDesign:
    """A finished error-space design.

    Attributes
    ----------
    cage_period_s : float
    omega_rad_s : float
    E : ndarray, shape (5, 5)
    F : ndarray, shape (5, 1)
    poles : ndarray, shape (5,)
    K : ndarray, shape (5,)
        ``(K1, K2)`` compensator gains, ``(K3, K4, K5)`` on ``(q, theta, e)``.
    Ec : ndarray, shape (2, 2)
    Fc : ndarray, shape (2,)
    Ecd : ndarray, shape (2, 2)
        ZOH discretisation of Ec at ``dt_s``.
    Fcd : ndarray, shape (2,)
    dt_s : float
    """

    cage_period_s: float
    omega_rad_s: float
    E: np.ndarray
    F: np.ndarray
    poles: np.ndarray
    K: np.ndarray
    Ec: np.ndarray
    Fc: np.ndarray
    Ecd: np.ndarray
    Fcd: np.ndarray
    dt_s: float

    @property
    def feedback_gains(self) -> np.ndarray:
        """``(K3, K4, K5)``: gains on q, theta and depth error, shape (3,)."""
        return self.K[2:]


def design_error_space(
    model: LinearModel,
    cage_period_s: float,
    poles: str | tuple[complex, ...] | list[complex] | np.ndarray = "tracking",
    dt_s: float = 0.125,
) -> ErrorSpaceDesign:
    """Design the error-space tracker for a sinusoidal cage of period ``cage_period_s``.

    Parameters
    ----------
    model : LinearModel
        The heave-free design model, states (q, theta, z), shapes (3, 3) and (3, 1).
    cage_period_s : float
        Period of the cage motion the internal model carries.
    poles : str or array_like, shape (5,)
        A name from :data:`POLE_SETS` or five poles (complex ones in conjugate pairs).
    dt_s : float
        Controller sample time for the discrete compensator.

    Returns
    -------
    ErrorSpaceDesign

    Raises
    ------
    DesignError
        If a pole is not in the open left half plane, the set is not five poles closed
        under conjugation, or (E, F) is not controllable.
    """
    require_finite(cage_period_s=cage_period_s, dt_s=dt_s)
    if cage_period_s <= 0 or dt_s <= 0:
        raise OutOfRangeError("cage_period_s and dt_s must be positive")
    p = resolve_poles(poles)
    n = model.A.shape[0] + 2
    if p.shape != (n,):
        raise DesignError(f"need {n} poles for the error-space system, got {p.size}")
    if np.any(p.real >= 0):
        raise DesignError(f"every pole must be in the open left half plane, got {p}")
    if not np.allclose(np.sort_complex(p), np.sort_complex(p.conj())):
        raise DesignError(f"complex poles must come in conjugate pairs, got {p}")
    omega = 2.0 * math.pi / cage_period_s
    Ar = np.array([[0.0, 1.0], [-(omega**2), 0.0]])
    Br = np.array([[0.0], [1.0]])
    E = np.block([[Ar, Br @ model.C], [np.zeros((n - 2, 2)), model.A]])
    F = np.vstack([np.zeros((2, 1)), model.B])
    rank = np.linalg.matrix_rank(ct.ctrb(E, F))
    if rank < n:
        raise DesignError(f"(E, F) is not controllable (rank {rank} of {n}); no design exists")
    try:
        K = np.asarray(ct.place(E, F, p)).ravel()
    except ValueError as exc:  # python-control refuses e.g. repeated poles beyond rank(B)
        raise DesignError(f"pole placement failed: {exc}") from exc
    Fc = np.array([-K[1], -K[0]])
    sysd = ct.c2d(ct.ss(Ar, Fc.reshape(2, 1), [[1.0, 0.0]], 0.0), dt_s, method="zoh")
    return ErrorSpaceDesign(
        cage_period_s=float(cage_period_s),
        omega_rad_s=omega,
        E=E,
        F=F,
        poles=p,
        K=K,
        Ec=Ar,
        Fc=Fc,
        Ecd=np.asarray(sysd.A),
        Fcd=np.asarray(sysd.B).ravel(),
        dt_s=float(dt_s),
    )


@dataclass
class ErrorSpaceOutput:
    """What one update produced (for telemetry): all in SI units."""

    planes_rad: float
    error_m: float
    ucomp_rad: float
    ufb_rad: float
    saturated: bool
    gate_open: bool
    gate_changed: bool


class ErrorSpaceController:
    """Discrete error-space tracker, pure: no I/O, no clock.

    Parameters
    ----------
    design : ErrorSpaceDesign
    gate_m : float
        The compensator is held at zero while ``|e| > gate_m`` (section V.A: 1 m).
    planes_limit_rad : float
        Symmetric saturation of the planes command.
    anti_windup : bool
        Off in the thesis. When on, the compensator is driven back by the part of its
        command the planes could not deliver (back-calculation in observer form,
        Astrom & Rundqwist 1989): ``xc[k+1] = Ecd xc + Fcd e + L (planes - raw)``. Unsaturated
        steps are unchanged; while saturated the compensator's own dynamics become
        ``Ecd - L [1 0]``, stable, instead of the undamped oscillator that winds up.
    aw_rate_rad_s : float
        Anti-windup: L places both eigenvalues of ``Ecd - L [1 0]`` at
        ``exp(-aw_rate_rad_s dt)`` (a double pole at ``-aw_rate_rad_s`` in continuous time).
        0.4 rad/s, near the tracking poles' 0.44-0.50 rad/s, is a compromise measured over
        0.2-0.5 rad/s on the saturating thesis cases: 0.5 settles Figure 12 sooner (37.6 s vs
        44.6 s), 0.3 gives Figure 14 the lowest RMS (1.46 cm vs 1.65 cm), 0.4 settles Figure 15
        soonest (17.1 s); 0.2 falls into a limit cycle on Figure 14 (85 cm).
    """

    def __init__(
        self,
        design: ErrorSpaceDesign,
        gate_m: float = 1.0,
        planes_limit_rad: float = 0.4,
        anti_windup: bool = False,
        aw_rate_rad_s: float = 0.4,
    ) -> None:
        require_finite(gate_m=gate_m, planes_limit_rad=planes_limit_rad, aw_rate_rad_s=aw_rate_rad_s)
        if gate_m <= 0 or planes_limit_rad <= 0 or aw_rate_rad_s <= 0:
            raise OutOfRangeError("gate_m, planes_limit_rad and aw_rate_rad_s must be positive")
        self.design = design
        self.gate_m = gate_m
        self.planes_limit_rad = planes_limit_rad
        self.anti_windup = anti_windup
        self.aw_rate_rad_s = aw_rate_rad_s
        # Ackermann on the dual: eig(Ecd - L H) = {z_aw, z_aw}, H = [1 0] picks ucomp.
        z_aw = math.exp(-aw_rate_rad_s * design.dt_s)
        self.aw_gain = np.asarray(ct.acker(design.Ecd.T, np.array([[1.0], [0.0]]), [z_aw, z_aw])).ravel()
        # the law's coefficients as Python floats (float arithmetic for one vehicle, see error_space_law)
        k3, k4, k5 = (float(k) for k in design.feedback_gains)
        self.gains = (k3, k4, k5)
        (e11, e12), (e21, e22) = design.Ecd.tolist()
        self.ecd = ((e11, e12), (e21, e22))
        self.fcd = (float(design.Fcd[0]), float(design.Fcd[1]))
        self.aw_pair = (float(self.aw_gain[0]), float(self.aw_gain[1]))
        self.xcom = np.zeros(2)
        self.gate_open: bool | None = None  # None until the first update after a reset

    def reset(self) -> None:
        """Compensator state back to zero (the thesis's start of mode 2)."""
        self.xcom = np.zeros(2)
        self.gate_open = None

    def initialise_bumpless(self, planes_rad: float, q_rad_s: float, theta_rad: float,
                            depth_m: float, command_m: float) -> None:
        """Set xcom1 so that the first update reproduces ``planes_rad`` (no jump).

        xcom2 is set so the compensator's output rate is zero at handover. Only used
        when the gate would be open; otherwise the compensator starts at zero anyway.
        """
        require_finite(planes_rad=planes_rad, q_rad_s=q_rad_s, theta_rad=theta_rad,
                       depth_m=depth_m, command_m=command_m)
        e = depth_m - command_m
        k3, k4, k5 = self.design.feedback_gains
        ufb = -k3 * q_rad_s - k4 * theta_rad - k5 * e
        # xcom1' = xcom2 + Fc1 e in continuous time: zero slope needs xcom2 = -Fc1 e.
        self.xcom = np.array([planes_rad - ufb, -self.design.Fc[0] * e])

    def update(self, q_rad_s: float, theta_rad: float, depth_m: float, command_m: float) -> ErrorSpaceOutput:
        """One 8 Hz step: planes command from the measured state and the cage command.

        Parameters
        ----------
        q_rad_s, theta_rad, depth_m : float
            Measured pitch rate, pitch, depth (positive down).
        command_m : float
            The depth to track now.

        Returns
        -------
        ErrorSpaceOutput
        """
        require_finite(q_rad_s=q_rad_s, theta_rad=theta_rad, depth_m=depth_m, command_m=command_m)
        ucomp = float(self.xcom[0])
        xcom = (ucomp, float(self.xcom[1]))
        planes, raw, ufb, gate, nxt = error_space_law(self, xcom, float(q_rad_s), float(theta_rad), float(depth_m),
                                                      float(command_m))
        gate_open = bool(gate)
        gate_changed = gate_open != self.gate_open and (self.gate_open is not None or gate_open)
        self.gate_open = gate_open
        self.xcom = np.array(nxt)
        return ErrorSpaceOutput(planes, depth_m - command_m, ucomp, ufb, planes != raw, gate_open, gate_changed)

    def update_batch(self, xcom: np.ndarray, q_rad_s: np.ndarray, theta_rad: np.ndarray, depth_m: np.ndarray,
                     command_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`update` for m vehicles at once (the same law, :func:`error_space_law`); no state kept here.

        Parameters
        ----------
        xcom : ndarray, shape (m, 2)
            Each vehicle's compensator state.
        q_rad_s, theta_rad, depth_m, command_m : ndarray, shape (m,)

        Returns
        -------
        planes_rad : ndarray, shape (m,)
        xcom_next : ndarray, shape (m, 2)
        """
        q, theta, z, cmd = (np.asarray(a, dtype=float) for a in (q_rad_s, theta_rad, depth_m, command_m))
        require_finite_array("inputs", np.stack([q, theta, z, cmd]))
        x = np.asarray(xcom, dtype=float)
        planes, _, _, _, nxt = error_space_law(self, (x[:, 0], x[:, 1]), q, theta, z, cmd)
        return planes, np.stack(nxt, axis=1)


def _clip(v: Any, limit: float) -> Any:
    """``v`` clipped to +-``limit``: Python's min/max for a float (a few times quicker than numpy's on a scalar)."""
    if isinstance(v, float):
        return min(max(v, -limit), limit)
    return np.minimum(np.maximum(v, -limit), limit)


def _held(gate_open: Any, v: Any) -> Any:
    """``v`` where the gate is open, else 0 (the compensator held at zero)."""
    if isinstance(v, float):
        return v if gate_open else 0.0
    return np.where(gate_open, v, 0.0)


def error_space_law(c: ErrorSpaceController, xcom: Any, q_rad_s: Any, theta_rad: Any, depth_m: Any,
                    command_m: Any) -> tuple[Any, Any, Any, Any, tuple[Any, Any]]:
    """Appendix E mode 2, once for one vehicle and for m vehicles alike: ``(planes_rad, raw_rad, ufb_rad, gate_open,
    (xcom1_next, xcom2_next))``.

    ``xcom`` is the compensator's state as a pair ``(xcom1, xcom2)``: floats for one vehicle, arrays of shape (m,)
    (e.g. the rows of a (2, m) array) for m; the inputs likewise floats or shape (m,). The 2x2 compensator is
    written out element by element, so one vehicle costs Python float arithmetic (no numpy call on a scalar) and m
    vehicles the same operations on arrays.
    """
    x1, x2 = xcom
    e = depth_m - command_m
    k3, k4, k5 = c.gains
    ufb = -k3 * q_rad_s - k4 * theta_rad - k5 * e
    raw = x1 + ufb
    planes = _clip(raw, c.planes_limit_rad)
    # abs(): the vehicle C code tests DepthError > 1.0 only (a deep vehicle never gates).
    gate_open = abs(e) <= c.gate_m
    (e11, e12), (e21, e22) = c.ecd
    f1, f2 = c.fcd
    n1 = e11 * x1 + e12 * x2 + f1 * e
    n2 = e21 * x1 + e22 * x2 + f2 * e
    if c.anti_windup:  # zero unless saturated
        l1, l2 = c.aw_pair
        n1 = n1 + l1 * (planes - raw)
        n2 = n2 + l2 * (planes - raw)
    return planes, raw, ufb, gate_open, (_held(gate_open, n1), _held(gate_open, n2))
