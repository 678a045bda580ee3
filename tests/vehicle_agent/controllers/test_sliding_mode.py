"""The sliding-mode regulator against eq 18/19 and Appendix E case 0, and on the eq 51 plant."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from cagetrack.errors import NonFiniteInputError
from cagetrack.vehicle import full_model, load_coefficients
from sim_bridge.plant import LinearPlant
from vehicle_agent.controllers.sliding_mode import (
    FT_PER_M,
    SlidingModeController,
    SlidingModeGains,
    design_sliding_surface,
)


def test_gains_are_appendix_e_case_0(thesis):
    """The default gains are the reference s, k, eta, phi and the C code's 1.2801."""
    ref = thesis["expected"]["sliding_mode"]
    g = SlidingModeGains()
    assert g.s == pytest.approx(tuple(ref["s"]))
    assert g.k == pytest.approx(tuple(ref["k"]))
    assert (g.eta, g.phi, g.gain) == (ref["eta"], ref["phi"], ref["gain_code"])


def test_update_is_the_c_code_formula():
    """One update equals the C code's expression evaluated by hand."""
    q, th, depth, cmd = 0.02, -0.05, 2.0, 3.0
    sigma = -0.7693 * (0 - q) - 0.6385 * (0 - th) + 0.0221 * (3.28 * (cmd - depth))
    expected = 1.2801 * (-0.4105 * q + 0.1086 * th + 1.0 * math.tanh(sigma / 0.5))
    out = SlidingModeController().update(q, th, depth, cmd)
    assert out.sigma == pytest.approx(sigma)
    assert out.planes_rad == pytest.approx(max(-0.4, min(0.4, expected)))


def _closed_loop_matrix(gain: float) -> np.ndarray:
    """eq 51 plant with the regulator linearised about sigma = 0 (tanh(x) ~ x)."""
    model = full_model(load_coefficients("aries"))
    s1, s2, s3 = SlidingModeGains().s
    k1, k2 = SlidingModeGains().k
    # sigma = s1 (0 - q) + s2 (0 - theta) + s3 * 3.28 * (0 - z); states (w, q, theta, z)
    sigma_row = np.array([0.0, -s1, -s2, -s3 * FT_PER_M])
    u_row = gain * (np.array([0.0, k1, k2, 0.0]) + sigma_row / 0.5)
    return model.A + model.B @ u_row.reshape(1, -1)


@pytest.mark.parametrize("which", ["gain_code", "gain_eq19"])
def test_linearised_loop_on_eq51_is_stable(which, thesis):
    """Both the code's and eq 19's leading gain give a stable loop on the full eq 51 plant."""
    gain = thesis["expected"]["sliding_mode"][which]
    eig = np.linalg.eigvals(_closed_loop_matrix(gain))
    assert np.all(eig.real < 0), eig


def test_code_gain_decays_twice_as_fast_as_eq19():
    """The slowest pair of the linearised eq 51 loop is -0.125 +- 0.145j with 1.2801 and -0.060 +- 0.112j
    with eq 19's 0.4994 (the module docstring's reason for flying 1.2801): twice the decay rate."""
    slowest = {}
    for gain in (1.2801, 0.4994):
        eig = np.linalg.eigvals(_closed_loop_matrix(gain))
        slowest[gain] = eig[np.argmax(eig.real)]
    assert slowest[1.2801].real == pytest.approx(-0.125, abs=5e-4)
    assert abs(slowest[1.2801].imag) == pytest.approx(0.145, abs=5e-4)
    assert slowest[0.4994].real == pytest.approx(-0.060, abs=5e-4)
    assert abs(slowest[0.4994].imag) == pytest.approx(0.112, abs=5e-4)
    assert slowest[1.2801].real < 2.0 * slowest[0.4994].real


def test_chosen_gain_regulates_eq51_plant_to_3m():
    """From rest at the surface, the 1.2801 regulator brings the eq 51 plant to 3 m and holds it to 1 cm over
    the last 20 s, overshooting by less than 0.3 m (it overshoots 0.20 m, 6.7 %; eq 19's 0.4994: 0.55 m)."""
    plant = LinearPlant(load_coefficients("aries"), 0.125, 0.0)
    ctl = SlidingModeController()
    depths = []
    for _ in range(int(80 / 0.125)):
        out = ctl.update(plant.x[1], plant.x[2], plant.depth_m, 3.0)
        plant.step(out.planes_rad)
        depths.append(plant.depth_m)
    depths_arr = np.array(depths)
    last20 = depths_arr[-160:]
    assert np.max(np.abs(last20 - 3.0)) < 0.01
    assert np.max(depths_arr) < 3.0 + 0.3  # a regulator: no large overshoot


def test_ten_metre_step_like_figure_2():
    """A 10 m depth change (Figure 2) overshoots by less than 6 % and is held to 1 mm at 80 s.

    The thesis prints no number for Figure 2, only that the response "is excellent" (II.C). Measured on
    the eq 51 plant: 0.587 m (5.9 %) at 26 s, within 5 % of the target from 30 s, 0.6 mm off at 80 s;
    eq 19's 0.4994 would overshoot 1.79 m (18 %).
    """
    plant = LinearPlant(load_coefficients("aries"), 0.125, 0.0)
    ctl = SlidingModeController()
    depths = []
    for _ in range(int(80 / 0.125)):
        plant.step(ctl.update(plant.x[1], plant.x[2], plant.depth_m, 10.0).planes_rad)
        depths.append(plant.depth_m)
    overshoot_m = max(depths) - 10.0
    assert 0.0 < overshoot_m < 0.06 * 10.0
    assert plant.depth_m == pytest.approx(10.0, abs=1e-3)


def test_surface_reproduced_from_appendix_a_model():
    """Eq 16/17 on Appendix A's pitch-depth model (6 ft/s, poles 0, -0.41, -0.42) gives eq 18's s."""
    rho, L, Iy, W, zg = 1.9903, 10.0, 100.0, 500.0, 0.5 / 12.0
    Mq_dot = -0.00625 * (rho / 2) * L**5
    Mq = -0.01530 * (rho / 2) * L**4
    Mpl = -0.02110 * (rho / 2) * L**2 * (L / 2) * (1 + 0.8)
    U = 6.0  # ft/s: the speed at which the printed surface results (Appendix A's file says 5)
    inertia = Iy - Mq_dot
    A = np.array([[Mq * U / inertia, -zg * W / inertia, 0.0], [1.0, 0.0, 0.0], [0.0, -U, 0.0]])
    B = np.array([[Mpl * U**2 / inertia], [0.0], [0.0]])
    s, k = design_sliding_surface(A, B, (0.0, -0.41, -0.42))
    np.testing.assert_allclose(s, [-0.7693, -0.6385, 0.0221], atol=5e-5)
    eig = np.linalg.eigvals(A - B @ k.reshape(1, -1))
    np.testing.assert_allclose(np.sort(eig.real), [-0.42, -0.41, 0.0], atol=1e-6)
    # the design needs (A, B) controllable: full rank, and with margin (the smallest singular value)
    assert np.linalg.matrix_rank(ct.ctrb(A, B)) == 3
    assert np.linalg.svd(ct.ctrb(A, B), compute_uv=False).min() > 1e-3 * np.linalg.norm(ct.ctrb(A, B))


def test_non_finite_input_refused():
    """NaN or inf measurements and commands are refused."""
    ctl = SlidingModeController()
    for args in ((math.nan, 0, 0, 3), (0, math.inf, 0, 3), (0, 0, math.nan, 3), (0, 0, 0, -math.inf)):
        with pytest.raises(NonFiniteInputError):
            ctl.update(*args)


def test_bad_gains_refused():
    """A zero boundary layer or a NaN gain is refused at construction."""
    with pytest.raises(ValueError):
        SlidingModeGains(phi=0.0)
    with pytest.raises(NonFiniteInputError):
        SlidingModeGains(gain=math.nan)
