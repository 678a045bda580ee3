"""What a parameter change redesigns: only design inputs, never the same value again, memoised designs (bounded)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cagetrack.errors import DesignError
from vehicle_agent import context
from vehicle_agent.controllers.error_space import POLE_SETS
from vehicle_agent.core import VehicleCore
from vehicle_agent.params import CAGE_PARAMS, ES_CONTROLLER_PARAMS, ES_DESIGN_PARAMS, SMC_PARAMS, SPECS, default_params

TRACKING = np.sort_complex(np.array(POLE_SETS["tracking"]))  # Appendix D: 1.1 x (-0.40, -0.42, -0.43, -0.44, -0.45)


@pytest.fixture
def designs(monkeypatch):
    """Counts pole placements (calls of design_error_space behind the memo), with an empty memo."""
    calls = []
    real = context.design_error_space

    def counting(*args, **kwargs):
        calls.append(args[1])
        return real(*args, **kwargs)

    context.error_space_design.cache_clear()
    monkeypatch.setattr(context, "design_error_space", counting)
    yield calls
    context.error_space_design.cache_clear()


def _closed_loop_poles(core: VehicleCore) -> np.ndarray:
    d = core.ctx.es.design
    return np.sort_complex(np.linalg.eigvals(d.E - d.F @ d.K.reshape(1, -1)))


def test_a_parameter_no_controller_is_built_from_rebuilds_nothing(designs):
    """HANDOFF_S, DEPTH_MAX_M, HOLD_DEPTH_M, ES_BUMPLESS changed: the same controller objects, no design."""
    core = VehicleCore()
    es, smc = core.ctx.es, core.ctx.smc
    designs.clear()
    for name, value in (("HANDOFF_S", 30.0), ("DEPTH_MAX_M", 30.0), ("HOLD_DEPTH_M", 4.0), ("ES_BUMPLESS", 0)):
        core.set_param(name, value)
    assert core.ctx.es is es and core.ctx.smc is smc and designs == []


def test_the_same_value_again_changes_nothing(designs):
    """CAGE_PERIOD_S 20 (its value) sent again: no redesign, the same controller."""
    core = VehicleCore()
    es = core.ctx.es
    designs.clear()
    core.set_param("CAGE_PERIOD_S", 20.0)
    assert core.ctx.es is es and designs == []


def test_a_design_parameter_redesigns_to_the_thesis_poles(designs):
    """CAGE_PERIOD_S 30: the internal model at 2 pi / 30 rad/s and eig(E - F K) at the Appendix D tracking poles."""
    core = VehicleCore()
    core.set_param("CAGE_PERIOD_S", 30.0)
    assert core.ctx.es.design.omega_rad_s == pytest.approx(2 * math.pi / 30)
    assert np.allclose(np.linalg.eigvals(core.ctx.es.design.Ec), [1j * 2 * math.pi / 30, -1j * 2 * math.pi / 30])
    assert np.allclose(_closed_loop_poles(core), TRACKING, atol=1e-6)
    assert core.ctx.cage.period_s == 30.0


def test_designs_are_memoised_by_their_inputs(designs):
    """Toggling CAGE_PERIOD_S 20 <-> 25 a hundred times places poles once per period; the design is the same
    object each time and still places the thesis poles."""
    core = VehicleCore()
    for k in range(100):
        core.set_param("CAGE_PERIOD_S", 25.0 if k % 2 == 0 else 20.0)
    assert sorted(designs) == [20.0, 25.0]
    first = core.ctx.es.design
    core.set_param("CAGE_PERIOD_S", 25.0)
    core.set_param("CAGE_PERIOD_S", 20.0)
    assert core.ctx.es.design is first
    assert np.allclose(_closed_loop_poles(core), TRACKING, atol=1e-6)


def test_the_memo_is_bounded(designs):
    """Forty distinct periods keep at most DESIGN_CACHE_SIZE designs."""
    core = VehicleCore()
    for k in range(40):
        core.set_param("CAGE_PERIOD_S", 30.0 + k)
    assert context.error_space_design.cache_info().currsize <= context.DESIGN_CACHE_SIZE


def test_a_controller_setting_keeps_the_design_and_the_compensator_state(designs):
    """ES_GATE_M changed while tracking: no pole placement, the same design, xcom and gate state carried."""
    core = VehicleCore()
    core.ctx.es.xcom = np.array([0.1, -0.02])
    core.ctx.es.gate_open = True
    design = core.ctx.es.design
    designs.clear()
    core.set_param("ES_GATE_M", 2.0)
    assert designs == [] and core.ctx.es.design is design and core.ctx.es.gate_m == 2.0
    assert core.ctx.es.xcom.tolist() == [0.1, -0.02] and core.ctx.es.gate_open is True


def test_a_sliding_mode_gain_rebuilds_only_the_sliding_mode_controller(designs):
    """SMC_GAIN 0.4994 (eq 19): a new sliding-mode controller with that gain, the error-space one untouched."""
    core = VehicleCore()
    es = core.ctx.es
    core.set_param("SMC_GAIN", 0.4994)
    assert core.ctx.smc.gains.gain == 0.4994 and core.ctx.es is es


def test_a_refused_design_changes_nothing():
    """A custom pole set with an unpaired complex pole is refused (DesignError): parameters and controllers stay."""
    core = VehicleCore(params=default_params(ES_POLE_SET=2))
    es = core.ctx.es
    with pytest.raises(DesignError, match="conjugate"):
        core.set_param("ES_P2_IM", 0.3)
    assert core.ctx.params["ES_P2_IM"] == 0.0 and core.ctx.es is es


def test_the_rebuild_groups_name_only_declared_parameters():
    """The rebuild groups name only declared parameters (a typo there would silently skip a redesign)."""
    declared = {s.name for s in SPECS}
    assert ES_DESIGN_PARAMS | ES_CONTROLLER_PARAMS | SMC_PARAMS | CAGE_PARAMS <= declared
