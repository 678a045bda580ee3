"""The sampled closed loop of the error-space tracker, built from what the controller does at runtime.

Not a test module: helpers shared by the controller tests and the scenario tests. The
controller is probed as a black box (its ``update`` is linear while the gate is open and the
planes are not saturated), so the matrices are the ones it really uses, not the design's
attributes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cagetrack.vehicle import LinearModel
from vehicle_agent.controllers.error_space import ErrorSpaceController


@dataclass(frozen=True)
class RuntimeLaw:
    """The controller's runtime law ``xc' = Ecd xc + Fcd e``, ``planes = xc1 - kq q - kth theta - ke e``.

    Attributes
    ----------
    Ecd : ndarray, shape (2, 2)
    Fcd : ndarray, shape (2,)
    ucomp_row : ndarray, shape (2,)
        planes per unit compensator state.
    k_fb : ndarray, shape (3,)
        ``(kq, kth, ke)``: planes = -k_fb . (q, theta, e) from the feedback part.
    """

    Ecd: np.ndarray
    Fcd: np.ndarray
    ucomp_row: np.ndarray
    k_fb: np.ndarray


def probe_runtime_law(ctl: ErrorSpaceController, command_m: float = 3.0) -> RuntimeLaw:
    """Read the runtime law off ``ctl.update`` (gate open, unsaturated probes; the state is reset)."""
    def step(xc, q=0.0, th=0.0, e=0.0):
        ctl.reset()
        ctl.xcom = np.array(xc, dtype=float)
        out = ctl.update(q, th, command_m + e, command_m)
        assert out.gate_open and not out.saturated
        return out.planes_rad, ctl.xcom.copy()

    # Compensator states of 0.1 with e = 0: the next state is 0.1 times a column of Ecd, the
    # planes 0.1 times the ucomp row (0.1 keeps the planes inside the 0.4 rad limit).
    cols, urow = [], []
    for j in range(2):
        probe = np.zeros(2)
        probe[j] = 0.1
        planes, nxt = step(probe)
        cols.append(nxt / 0.1)
        urow.append(planes / 0.1)
    _, fcd = step([0.0, 0.0], e=0.5)  # inside the 1 m gate, planes 0.26 rad: unsaturated
    fcd = fcd / 0.5
    eps = 1e-3
    k_fb = np.array([-step([0.0, 0.0], q=eps)[0], -step([0.0, 0.0], th=eps)[0],
                     -step([0.0, 0.0], e=eps)[0]]) / eps
    ctl.reset()
    return RuntimeLaw(np.column_stack(cols), fcd, np.array(urow), k_fb)


def sampled_closed_loop(law: RuntimeLaw, plant: LinearModel, dt_s: float) -> tuple[np.ndarray, np.ndarray,
                                                                                   np.ndarray]:
    """Plant ZOH at ``dt_s`` + the runtime compensator + state feedback, input the cage depth r.

    States ``(plant states, xc1, xc2)``; the plant's states end with (q, theta, z) (the eq 51
    full model has w in front); output ``e = z - r``.

    Returns
    -------
    A : ndarray, shape (n + 2, n + 2)
    B : ndarray, shape (n + 2, 1)
    C : ndarray, shape (1, n + 2)
        ``e = C x - r`` (the feed-through -1 is left to :func:`error_gain`).
    """
    Ad, Bd = plant.discretize(dt_s)
    n = Ad.shape[0]
    kx = np.zeros(n)
    kx[-3:] = law.k_fb  # no feedback on heave (the design model has none)
    cz = np.zeros(n)
    cz[-1] = 1.0
    A = np.block([[Ad - Bd @ kx.reshape(1, -1), Bd @ law.ucomp_row.reshape(1, -1)],
                  [law.Fcd.reshape(2, 1) @ cz.reshape(1, -1), law.Ecd]])
    # e = z - r: the feedback -ke e gives +ke r to the planes, the compensator gets -Fcd r
    B = np.vstack([Bd * law.k_fb[2], -law.Fcd.reshape(2, 1)])
    C = np.hstack([cz, np.zeros(2)]).reshape(1, -1)
    return A, B, C


def error_gain(loop: tuple[np.ndarray, np.ndarray, np.ndarray], omega_rad_s: float, dt_s: float) -> complex:
    """e/r of the sampled loop at ``z = exp(j omega dt)`` (steady state for a sinusoidal cage)."""
    A, B, C = loop
    z = np.exp(1j * omega_rad_s * dt_s)
    return complex((C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B)).item() - 1.0)
