"""The payload weighs what it weighs: the welds carry m g, each arm its share m g / N.

The truth is static equilibrium: a payload at rest, held by its welds alone (no contacts, no
gravity compensation), takes ``m g`` upwards from them. The weld forces are read here from
MuJoCo's constraint rows (``efc_type``, ``efc_id``), independently of the metric code.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from iiwa_coop.config import load_scenario
from iiwa_coop.results.metrics import GRAVITY_M_S2, summarize
from iiwa_coop.results.outputs import DeferredSignals
from iiwa_coop.run.assemble import assemble
from iiwa_coop.run.sim import Simulation, simulate
from tests.conftest import SCENARIOS


def _symmetric_hold(mass_kg: float):
    """circle10's ten arms, all alike on an exact ring, holding still for 2 s."""
    return load_scenario(
        SCENARIOS / "circle10.yaml",
        [
            "output.video=false",
            "controller.method=hold",
            "duration=2",
            "arms.initial_joints.std=0",
            "arms.placement_jitter=0",
            f"payload.mass={mass_kg}",
        ],
    )[0]


def _weld_forces_on_payload_n(loop: Simulation) -> np.ndarray:
    """(N, 3) world-frame force each weld exerts on the payload, from MuJoCo's rows.

    A weld's first three rows are its translational ones, with Jacobian ``J_flange -
    J_grasp``: their force acts on the flange, its opposite on the payload."""
    data, scene = loop.data, loop.scene
    rows = np.flatnonzero(data.efc_type[: data.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
    force = np.zeros((scene.n_arms, 3))
    for arm, weld in enumerate(scene.weld_ids):
        mine = rows[data.efc_id[rows] == weld]
        assert mine.size == 6
        force[arm] = -data.efc_force[mine[:3]]
    return force


@pytest.mark.parametrize("mass_kg", [2.0, 20.0])
def test_the_welds_carry_the_payload_weight(mass_kg):
    s = _symmetric_hold(mass_kg)
    loop = Simulation(assemble(s))
    assert loop.scene.model.body_gravcomp[loop.scene.payload_body_id] == 0.0
    np.testing.assert_allclose(loop.scene.model.opt.gravity, [0.0, 0.0, -GRAVITY_M_S2])
    loop.run(None, 0.0, DeferredSignals())
    weight_n = mass_kg * GRAVITY_M_S2
    force = _weld_forces_on_payload_n(loop)
    assert force[:, 2].sum() == pytest.approx(weight_n, rel=0.02)
    np.testing.assert_allclose(force[:, 2], weight_n / s.arms.count, rtol=0.10)


@pytest.mark.parametrize("mass_kg", [2.0, 20.0])
def test_weld_force_static_is_the_share_of_the_weight(mass_kg):
    s = _symmetric_hold(mass_kg)
    m = summarize(simulate(s))
    assert m["status"] == "completed" and m["mujoco_warnings"] == 0
    assert m["payload_weight_n"] == pytest.approx(mass_kg * 9.81, rel=1e-12)
    share_n = mass_kg * 9.81 / s.arms.count
    assert len(m["weld_force_static_n"]) == s.arms.count
    np.testing.assert_allclose(m["weld_force_static_n"], share_n, rtol=0.10)
    assert m["stretch_max_m"] < 1e-4
