"""The thesis's laws on array-shaped state (update_batch) against the single vehicle's update, row by row."""

from __future__ import annotations

import numpy as np
import pytest

from cagetrack.errors import NonFiniteInputError
from cagetrack.vehicle import design_model, load_coefficients
from vehicle_agent.controllers.error_space import ErrorSpaceController, design_error_space
from vehicle_agent.controllers.sliding_mode import SlidingModeController

M = 64


def _inputs(seed: int) -> tuple[np.ndarray, ...]:
    """m vehicles' pitch rate, pitch, depth and command; depths up to 2 m off so the gate shuts on some."""
    rng = np.random.default_rng(seed)
    return (rng.normal(0, 0.05, M), rng.normal(0, 0.1, M), rng.uniform(2, 6, M), rng.uniform(2, 6, M))


def test_sliding_mode_batch_equals_each_vehicle_alone() -> None:
    """Each row of the batch's planes command is the single vehicle's, saturation included."""
    c = SlidingModeController()
    q, theta, z, cmd = _inputs(1)
    planes, sigma = c.update_batch(q, theta, z, cmd)
    one = [c.update(*map(float, row)) for row in zip(q, theta, z, cmd, strict=True)]
    np.testing.assert_allclose(planes, [o.planes_rad for o in one], rtol=0, atol=1e-15)
    np.testing.assert_allclose(sigma, [o.sigma for o in one], rtol=0, atol=1e-15)
    assert any(o.saturated for o in one) and not all(o.saturated for o in one)


@pytest.mark.parametrize("anti_windup", [False, True])
def test_error_space_batch_equals_each_vehicle_alone_over_steps(anti_windup: bool) -> None:
    """Forty steps of m compensators as one array keep every row's planes and compensator state the single
    controller's (gate at 1 m, saturation at 0.4 rad, anti-windup as given)."""
    design = design_error_space(design_model(load_coefficients("aries")), 20.0)
    batch = ErrorSpaceController(design, anti_windup=anti_windup)
    singles = [ErrorSpaceController(design, anti_windup=anti_windup) for _ in range(M)]
    xcom = np.zeros((M, 2))
    gated = saturated = 0
    for k in range(40):
        q, theta, z, cmd = _inputs(100 + k)
        planes, xcom = batch.update_batch(xcom, q, theta, z, cmd)
        for i, c in enumerate(singles):
            o = c.update(float(q[i]), float(theta[i]), float(z[i]), float(cmd[i]))
            assert planes[i] == pytest.approx(o.planes_rad, abs=1e-14)  # gemm and gemv: the last bit
            np.testing.assert_allclose(xcom[i], c.xcom, rtol=0, atol=1e-14)
            gated += not o.gate_open
            saturated += o.saturated
    assert gated and saturated  # both branches were exercised


def test_batch_laws_refuse_a_non_finite_entry() -> None:
    """One NaN among m vehicles' inputs is refused, as the single vehicle's update refuses it."""
    q, theta, z, cmd = _inputs(2)
    z[5] = np.nan
    with pytest.raises(NonFiniteInputError):
        SlidingModeController().update_batch(q, theta, z, cmd)
    design = design_error_space(design_model(load_coefficients("aries")), 20.0)
    with pytest.raises(NonFiniteInputError):
        ErrorSpaceController(design).update_batch(np.zeros((M, 2)), q, theta, z, cmd)
