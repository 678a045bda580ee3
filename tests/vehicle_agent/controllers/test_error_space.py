"""The error-space design against the thesis (IV.C.3, Fig 13, Appendix E) and physics."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from cagetrack.errors import DesignError, NonFiniteInputError
from cagetrack.vehicle import LinearModel, design_model, load_coefficients
from vehicle_agent.controllers.error_space import (
    ErrorSpaceController,
    design_error_space,
)

PRINTED = 5e-5

# Section IV.C.3 prints E with three decimals in places (-0.133, -1.41).
E_PRINTED = np.array([
    [0, 1, 0, 0, 0],
    [-0.0987, 0, 0, 0, 1],
    [0, 0, -6.7012, -0.133, 0],
    [0, 0, 1, 0, 0],
    [0, 0, 0, -1.41, 0],
])
F_PRINTED = np.array([0, 0, -1.1191, 0, 0])


@pytest.fixture(scope="module")
def model():
    return design_model(load_coefficients("aries"))


@pytest.fixture(scope="module")
def tracking(model, thesis):
    return design_error_space(model, thesis["expected"]["error_space"]["cage_period_s"], "tracking")


@pytest.fixture(scope="module")
def damped(model):
    return design_error_space(model, 20.0, "damped")


def test_omega_and_error_space_matrices(tracking, thesis):
    """omega = 0.3142 rad/s and E, F equal section IV.C.3 to the printed precision."""
    assert tracking.omega_rad_s == pytest.approx(thesis["expected"]["error_space"]["omega"], abs=PRINTED)
    np.testing.assert_allclose(tracking.E, E_PRINTED, atol=5e-4)
    np.testing.assert_allclose(tracking.F.ravel(), F_PRINTED, atol=PRINTED)


def test_tracking_poles_and_gains(tracking, thesis):
    """The tracking pole set is the printed one (real poles) and K equals the printed gains."""
    ref = thesis["expected"]["error_space"]
    np.testing.assert_allclose(np.sort_complex(tracking.poles), np.sort(ref["poles"]), atol=PRINTED)
    np.testing.assert_allclose(tracking.K, ref["k"], atol=PRINTED)


def test_closed_loop_eigenvalues_are_the_requested_poles(tracking, damped):
    """eig(E - F K) equals the requested poles for both thesis pole sets."""
    for d in (tracking, damped):
        eig = np.linalg.eigvals(d.E - d.F @ d.K.reshape(1, -1))
        np.testing.assert_allclose(np.sort_complex(eig), np.sort_complex(d.poles), atol=1e-6)


def test_discrete_compensator_matches_appendix_e(tracking, thesis):
    """Ecd and Fcd at dt = 0.125 s equal the Appendix E C-code coefficients to the printed 4 decimals.

    This cannot tell ZOH from Tustin (a Tustin Ecd[0, 1] = 0.124952 is 4.8e-5 from the printed
    0.1250, inside 5e-5): test_runtime_compensator_is_the_zoh_of_the_internal_model does.
    """
    ref = thesis["expected"]["error_space"]
    np.testing.assert_allclose(tracking.Ecd, ref["Ecd"], atol=PRINTED)
    np.testing.assert_allclose(tracking.Fcd, ref["Fcd"], atol=PRINTED)


def test_damped_set_matches_figure_13(damped, thesis):
    """The damped set gives Figure 13's poles, ufb coefficients and Fcd."""
    ref = thesis["expected"]["error_space_damped"]
    np.testing.assert_allclose(np.sort_complex(damped.poles),
                               np.sort_complex([complex(p.replace(" ", "")) for p in ref["poles"]]),
                               atol=PRINTED)
    k3, k4, k5 = damped.feedback_gains
    # ufb = -K3 q - K4 theta - K5 e is printed as coefficients of (q, theta, e)
    np.testing.assert_allclose([-k3, -k4, -k5], ref["ufb"], atol=PRINTED)
    np.testing.assert_allclose(damped.Fcd, ref["Fcd"], atol=PRINTED)


def test_runtime_feedback_is_appendix_e_case_2(tracking):
    """One update with the compensator at zero is ufb = -3.8847 q + 1.7725 theta - 0.5133 e."""
    ctl = ErrorSpaceController(tracking)
    q, th, depth, cmd = 0.01, -0.02, 3.3, 3.0
    out = ctl.update(q, th, depth, cmd)
    e = depth - cmd
    assert out.planes_rad == pytest.approx(-3.8847 * q + 1.7725 * th - 0.5133 * e, abs=1e-4)
    # then the compensator moves as Appendix E: xcom1' = -0.0026 e, xcom2' = 0.0045 e
    np.testing.assert_allclose(ctl.xcom, [-0.0026 * e, 0.0045 * e], atol=5e-5 * abs(e) + 1e-9)


def test_zero_steady_state_error_at_the_cage_frequency(model, tracking):
    """The closed loop's error-to-reference transfer function vanishes at omega (internal model)."""
    d = tracking
    k3, k4, k5 = d.feedback_gains
    # Compensator xc' = Ec xc + Fc e, ucomp = xc1; plant = design model (q, theta, z).
    # Closed loop e = y - r with u = C e - Kx x_tilde, x_tilde = (q, theta, z - r).
    A, B = model.A, model.B
    Kx = np.array([k3, k4, k5])
    # states (xs, xc); input r
    Acl = np.block([[A - B @ Kx.reshape(1, -1), B @ np.array([[1.0, 0.0]])],
                    [d.Fc.reshape(2, 1) @ model.C, d.Ec]])
    Bcl = np.vstack([B * k5, -d.Fc.reshape(2, 1)])
    Ccl = np.hstack([model.C, np.zeros((1, 2))])
    err = ct.ss(Acl, Bcl, Ccl, -1.0)  # e = z - r
    assert np.all(np.linalg.eigvals(Acl).real < 0)
    assert abs(err(1j * d.omega_rad_s)) < 1e-9
    assert abs(err(1j * 2.0 * d.omega_rad_s)) > 1e-3  # it is not zero everywhere


def test_pole_in_right_half_plane_is_refused(model):
    """A pole with non-negative real part is refused with a clear error."""
    with pytest.raises(DesignError, match="left half plane"):
        design_error_space(model, 20.0, [-0.4, -0.42, 0.1, -0.44, -0.45])


def test_wrong_pole_count_and_unpaired_complex_refused(model):
    """Four poles, or a complex pole without its conjugate, are refused."""
    with pytest.raises(DesignError, match="5 poles"):
        design_error_space(model, 20.0, [-0.4, -0.42, -0.43, -0.44])
    with pytest.raises(DesignError, match="conjugate"):
        design_error_space(model, 20.0, [-0.4, -0.42 + 0.1j, -0.43, -0.44, -0.45])


def test_unknown_pole_set_name_refused(model):
    """An unknown pole-set name lists the known ones."""
    with pytest.raises(DesignError, match="tracking"):
        design_error_space(model, 20.0, "fastest")


def test_uncontrollable_design_is_refused(model):
    """A model whose planes have no effect cannot be designed for."""
    dead = LinearModel(model.A, np.zeros_like(model.B), model.C, model.states)
    with pytest.raises(DesignError, match="not controllable"):
        design_error_space(dead, 20.0, "tracking")


def test_non_finite_input_refused(tracking):
    """NaN or inf measurements are refused and the compensator state is untouched."""
    ctl = ErrorSpaceController(tracking)
    ctl.update(0.0, 0.0, 3.2, 3.0)
    before = ctl.xcom.copy()
    for bad in (math.nan, math.inf):
        with pytest.raises(NonFiniteInputError):
            ctl.update(bad, 0.0, 3.0, 3.0)
        with pytest.raises(NonFiniteInputError):
            ctl.update(0.0, 0.0, 3.0, bad)
    np.testing.assert_array_equal(ctl.xcom, before)
    with pytest.raises(NonFiniteInputError):
        design_error_space(design_model(load_coefficients("aries")), math.nan)


def test_gate_uses_absolute_error(tracking):
    """The compensator stays at zero for |e| > 1 m on either side (the C code tested e > 1 only)."""
    for depth in (1.5, 4.5):  # 1.5 m too shallow (e = -1.5) and too deep (e = +1.5)
        ctl = ErrorSpaceController(tracking)
        for _ in range(10):
            out = ctl.update(0.0, 0.0, depth, 3.0)
        assert not out.gate_open
        np.testing.assert_array_equal(ctl.xcom, [0.0, 0.0])


def test_planes_saturate_at_limit(tracking):
    """A large error commands exactly the 0.4 rad limit."""
    out = ErrorSpaceController(tracking).update(0.0, 0.0, 10.0, 3.0)
    assert abs(out.planes_rad) == pytest.approx(0.4)
    assert out.saturated


def _runtime(d):
    """The controller's runtime law for design ``d`` and the sampled-loop helpers (imported here, not at the
    top, so the module's import block stays as it is for the concurrent module moves)."""
    from tests.vehicle_agent.controllers import sampled_loop

    return sampled_loop.probe_runtime_law(ErrorSpaceController(d)), sampled_loop


def _full_plant():
    from cagetrack.vehicle import full_model

    return full_model(load_coefficients("aries"))


def _internal_model(period_s: float) -> np.ndarray:
    """The continuous cage model Ar = [[0, 1], [-w^2, 0]] of eq 50 (w = 2 pi / T), shape (2, 2)."""
    w = 2.0 * math.pi / period_s
    return np.array([[0.0, 1.0], [-(w**2), 0.0]])


@pytest.mark.parametrize("which", ["tracking", "damped"])
def test_runtime_compensator_is_the_zoh_of_the_internal_model(which, request):
    """The compensator the controller runs is the ZOH of the internal model to 1e-12: Ecd = expm(Ar dt),
    Fcd = int_0^dt expm(Ar s) ds Fc with Fc = (-K2, -K1) (Appendix D: ``[Ecd,Fcd]=c2d(Ec,Fc,dt)``).

    Tustin would give an Ecd 1.6e-5 away (Ecd[0, 1] 0.124952 against 0.124968; the others 1.6e-6
    and 2e-7) and an Fcd 6e-7 away: both round to the Appendix E numbers, so only this check
    (and the frequency check below) can tell the two apart.
    """
    import scipy.linalg

    d = request.getfixturevalue(which)
    dt = d.dt_s
    law, _ = _runtime(d)
    Ar = _internal_model(20.0)
    np.testing.assert_allclose(law.Ecd, scipy.linalg.expm(Ar * dt), rtol=0, atol=1e-12)
    aug = np.zeros((3, 3))
    aug[:2, :2] = Ar * dt
    aug[:2, 2] = np.array([-d.K[1], -d.K[0]]) * dt
    np.testing.assert_allclose(law.Fcd, scipy.linalg.expm(aug)[:2, 2], rtol=0, atol=1e-12)
    # the internal model's poles are exactly exp(+-j w dt): Tustin warps them by 1.6e-6 rad
    eig = np.linalg.eigvals(law.Ecd)
    np.testing.assert_allclose(np.sort(np.angle(eig)), [-d.omega_rad_s * dt, d.omega_rad_s * dt], rtol=0,
                               atol=1e-12)
    np.testing.assert_allclose(np.abs(eig), 1.0, rtol=0, atol=1e-12)


@pytest.mark.parametrize("which", ["tracking", "damped"])
def test_sampled_closed_loop_is_stable(which, request):
    """Plant ZOH at 0.125 s + the runtime compensator + state feedback: every eigenvalue inside the unit
    circle, on the eq 51 full plant the simulator flies and on the eq 53 design model.

    Spectral radii: tracking 0.9737 (full) / 0.9747 (design), damped 0.9901 / 0.9839. Sampling moves the
    tracking set's clustered poles (-0.44 ... -0.495, 0.011 apart) far: the sampled design-model loop's
    slowest mode decays at 0.205 rad/s, not 0.44; a five-fold near-repeated root is that sensitive.
    """
    d = request.getfixturevalue(which)
    law, sl = _runtime(d)
    for plant in (_full_plant(), design_model(load_coefficients("aries"))):
        A, _, _ = sl.sampled_closed_loop(law, plant, d.dt_s)
        radius = np.max(np.abs(np.linalg.eigvals(A)))
        assert radius < 1.0 - 1e-3, (which, plant.states, radius)


def test_damped_set_is_the_slower_sampled_loop(tracking, damped):
    """The damped set's slowest sampled mode (full plant) decays slower than the tracking set's: the
    physics behind "a longer time to reach zero error tracking" (V.A, Figure 13): 0.9901 against 0.9737."""
    radius = {}
    for name, d in (("tracking", tracking), ("damped", damped)):
        law, sl = _runtime(d)
        A, _, _ = sl.sampled_closed_loop(law, _full_plant(), d.dt_s)
        radius[name] = np.max(np.abs(np.linalg.eigvals(A)))
    assert radius["damped"] > radius["tracking"] + 0.01


@pytest.mark.parametrize("which", ["tracking", "damped"])
def test_sampled_loop_has_zero_error_at_the_cage_frequency(which, request):
    """The sampled loop's e/r at z = exp(j w dt) is below 1e-9 on the full plant (exactly zero but for
    rounding: 3e-16 to 2e-14), and not zero elsewhere.

    A Tustin compensator would put its poles at w' = w (1 - 1.3e-4) and leave |e/r| = 2.9e-4 (tracking)
    and 7.3e-4 (damped) at the cage frequency: 0.15 mm and 0.37 mm of steady error on the 0.5 m cage.
    """
    d = request.getfixturevalue(which)
    law, sl = _runtime(d)
    loop = sl.sampled_closed_loop(law, _full_plant(), d.dt_s)
    assert abs(sl.error_gain(loop, d.omega_rad_s, d.dt_s)) < 1e-9
    assert abs(sl.error_gain(loop, 2.0 * d.omega_rad_s, d.dt_s)) > 1e-3
