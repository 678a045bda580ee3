"""The ARIES model against the matrices the thesis prints (eq 51-54) and against physics."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from cagetrack.errors import CagetrackError, NonFiniteInputError, OutOfRangeError
from cagetrack.vehicle import (
    CoefficientRows,
    bias_input_matrix,
    design_model,
    full_matrices,
    full_model,
    load_coefficients,
    mass_matrices,
    planes_to_depth_gain,
    save_coefficients,
)

PRINTED = 5e-5  # the thesis prints four decimals


@pytest.fixture(scope="module")
def aries():
    return load_coefficients("aries")


def test_coefficients_match_appendix_d(aries, thesis):
    """The bundled coefficients file holds the Appendix D values of the reference file."""
    ref = thesis["vehicle"]["aries"]
    for name in ("U", "rho", "m", "Iyy", "Zw_dot", "Mq_dot", "Zw", "Zq", "Zdpl", "Mw", "Mq",
                 "Mtheta", "Mdpl"):
        assert getattr(aries, name) == pytest.approx(ref[name]), name
    assert aries.L == pytest.approx(ref["L"], abs=1e-4)
    assert aries.planes_limit_rad == ref["planes_limit"]
    # Mw_dot = Zq_dot = -0.00253 (rho/2) L^4, "about -121.83" (Appendix D)
    assert aries.Mw_dot == pytest.approx(-121.83, abs=0.01)
    assert aries.Zq_dot == aries.Mw_dot


def test_full_model_matches_eq51_eq52(aries, thesis):
    """As = M^-1 A and Bs = M^-1 B equal eq 51 and eq 52 to the printed precision."""
    ref = thesis["expected"]["full_model"]
    model = full_model(aries)
    np.testing.assert_allclose(model.A, np.array(ref["As"]), atol=PRINTED)
    np.testing.assert_allclose(model.B.ravel(), np.array(ref["Bs"]), atol=PRINTED)


def test_full_model_is_m_inverse_a(aries):
    """The full model satisfies M As = A and M Bs = B exactly (it is eq 36 solved)."""
    M, A, B = mass_matrices(aries)
    model = full_model(aries)
    np.testing.assert_allclose(M @ model.A, A, atol=1e-9)
    np.testing.assert_allclose(M @ model.B, B, atol=1e-9)


def test_design_model_matches_eq53_eq54(aries, thesis):
    """The heave-free design model equals eq 53 and eq 54 to the printed precision."""
    ref = thesis["expected"]["design_model"]
    model = design_model(aries)
    np.testing.assert_allclose(model.A, np.array(ref["Asm"]), atol=PRINTED)
    np.testing.assert_allclose(model.B.ravel(), np.array(ref["Bsm"]), atol=PRINTED)


def test_zoh_discretisation_is_the_matrix_exponential(aries, thesis):
    """ZOH at 0.125 s gives Ad = expm(As dt) and Bd = int expm(As s) ds Bs."""
    dt = thesis["vehicle"]["aries"]["dt"]
    model = full_model(aries)
    Ad, Bd = model.discretize(dt)
    n = model.A.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = model.A * dt
    aug[:n, n:] = model.B * dt
    big = scipy.linalg.expm(aug)
    np.testing.assert_allclose(Ad, big[:n, :n], atol=1e-12)
    np.testing.assert_allclose(Bd, big[:n, n:], atol=1e-12)


def test_open_loop_physics(aries):
    """Depth is a pure integrator (one zero eigenvalue); the other modes are stable."""
    eig = np.linalg.eigvals(full_model(aries).A)
    assert np.sum(np.abs(eig) < 1e-9) == 1
    assert np.all(eig[np.abs(eig) > 1e-9].real < 0)


def test_planes_to_depth_gain_decreases_with_frequency(aries):
    """|G(j w)| of planes to depth falls as the cage period shortens, as 1/w^2 over 30-60 s: depth integrates
    pitch, and pitch integrates the planes' moment above the Mtheta/Mq corner (0.02 rad/s)."""
    model = full_model(aries)
    periods = (12.0, 20.0, 30.0, 60.0)
    gains = [planes_to_depth_gain(model, T) for T in periods]
    assert all(g2 > g1 for g1, g2 in zip(gains, gains[1:], strict=False))
    assert all(math.isfinite(g) and g > 0 for g in gains)
    # two integrations: doubling the period from 30 s to 60 s multiplies |G| by about 4 (measured 3.99)
    assert gains[3] / gains[2] == pytest.approx((60.0 / 30.0) ** 2, rel=0.05)


def test_missing_file_is_a_clear_error(tmp_path):
    """A missing coefficients file is refused with its path in the message."""
    with pytest.raises(CagetrackError, match="not found"):
        load_coefficients(tmp_path / "nope.toml")


def test_nan_coefficient_is_refused(tmp_path, aries):
    """A NaN coefficient in a file is refused naming the coefficient."""
    path = tmp_path / "bad.toml"
    save_coefficients(aries, path)
    path.write_text(path.read_text().replace("Zw = -764.0", "Zw = nan"))
    with pytest.raises(NonFiniteInputError, match="Zw"):
        load_coefficients(path)


def test_missing_and_unknown_coefficients_are_refused(tmp_path):
    """A file lacking a coefficient, or naming an unknown one, is refused."""
    path = tmp_path / "short.toml"
    path.write_text("[coefficients]\nU = 1.41\n")
    with pytest.raises(CagetrackError, match="lacks"):
        load_coefficients(path)
    full = load_coefficients("aries")
    save_coefficients(full, path)
    path.write_text(path.read_text().replace("[limits]", "Zfoo = 1.0\n\n[limits]"))
    with pytest.raises(CagetrackError, match="unknown"):
        load_coefficients(path)


def test_unphysical_mass_is_refused(aries):
    """A negative mass is refused."""
    with pytest.raises(OutOfRangeError):
        aries.replace(m=-1.0)


def test_save_and_load_round_trip(tmp_path, aries):
    """Saved coefficients load back identical."""
    path = tmp_path / "aries_copy.toml"
    save_coefficients(aries, path, source="test")
    assert load_coefficients(path) == aries


def test_stacked_coefficients_give_each_vehicles_own_model_to_the_bit(aries):
    """m vehicles built at once (CoefficientRows) give, row by row, the very matrices each vehicle's own
    full_model and bias_input_matrix give."""
    rng = np.random.default_rng(4)
    names = ("Zw_dot", "Zq_dot", "Mw_dot", "Mq_dot", "Zw", "Zq", "Mw", "Mq", "Mtheta", "Zdpl", "Mdpl")
    factors = {n: rng.uniform(0.8, 1.2, 50) for n in names}
    rows = CoefficientRows.scaled(aries, factors, 50)
    As, Bs = full_matrices(rows)
    Bb = bias_input_matrix(rows)
    assert As.shape == (50, 4, 4) and Bs.shape == (50, 4, 1) and Bb.shape == (50, 4, 2)
    for i in range(50):
        one = aries.replace(**{n: getattr(aries, n) * float(factors[n][i]) for n in names})
        model = full_model(one)
        np.testing.assert_array_equal(As[i], model.A)
        np.testing.assert_array_equal(Bs[i], model.B)
        np.testing.assert_array_equal(Bb[i], bias_input_matrix(one))


def test_stacked_coefficients_refuse_a_row_without_mass_or_finite_values(aries):
    """A row whose total mass is not positive, or a non-finite coefficient, is refused, naming the trouble."""
    with pytest.raises(OutOfRangeError, match="total mass"):
        CoefficientRows.scaled(aries, {"Zw_dot": np.array([1.0, -100.0])}, 2)
    with pytest.raises(OutOfRangeError, match="Mq"):
        CoefficientRows.scaled(aries, {"Mq": np.array([1.0, np.nan])}, 2)
