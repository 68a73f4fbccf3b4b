"""Collision avoidance between arms (``controller.avoidance``): the velocity-damper rows and
the crowded scenario that needs them.

Truths used: MuJoCo's own point Jacobians (``mj_jac``) and distances (``mj_geomDistance``,
by finite differences of the joint angles), daqp's optimum with the rows, the clearance of
the recorded joint angles replayed through MuJoCo's distance query
(:class:`iiwa_coop.world.clearance.Clearance`), hand computations.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from iiwa_coop.config import load_scenario
from iiwa_coop.config.schema import Scenario
from iiwa_coop.control.avoidance import Avoidance, Damper
from iiwa_coop.control.bounds import velocity_bounds
from iiwa_coop.control.controller import ExactQPSolver
from iiwa_coop.control.qp import ArmQPs, kkt_residuals, solve_exact_rows
from iiwa_coop.errors import ConfigError
from iiwa_coop.results.metrics import payload_world_pose, summarize
from iiwa_coop.results.rollout import Rollout
from iiwa_coop.run.assemble import build_scene_checked
from iiwa_coop.run.sim import simulate
from iiwa_coop.world.clearance import ARM_ARM, ARM_PAYLOAD, Clearance
from iiwa_coop.world.scene import Scene
from tests.conftest import SCENARIOS

QUIET = ["output.video=false", "output.plots=false"]


def crowded(*overrides: str) -> Scenario:
    return load_scenario(SCENARIOS / "crowded8.yaml", [*QUIET, *overrides])[0]


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"influence_m": 0.005}, "controller.avoidance.influence_m"),
        ({"safety_m": -0.01}, "controller.avoidance.safety_m"),
        ({"xi_m_s": 0.0}, "controller.avoidance.xi"),
        ({"max_rows": 0}, "controller.avoidance.max_rows"),
    ],
)
def test_bad_damper_is_rejected(kwargs: dict, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        Damper(**kwargs)


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("controller.avoidance.influence_m=0.005", "controller.avoidance.influence_m"),
        ("controller.method=pinv", "controller.avoidance"),
        ("controller.avoidance.type=barrier", "controller.avoidance.type"),
    ],
)
def test_bad_avoidance_keys_are_rejected(override: str, key: str) -> None:
    with pytest.raises(ConfigError, match=key):
        crowded(override)


def test_avoidance_is_off_by_default() -> None:
    s = load_scenario(SCENARIOS / "circle10.yaml", QUIET)[0]
    assert s.controller.avoidance is None


def min_arm_clearance(scene: Scene, q: np.ndarray, every: int = 10) -> tuple[float, float]:
    """The smallest arm-arm distance over the recorded joint angles ``q`` (T, N, 7), every
    ``every``-th row, by MuJoCo's query; and the row's index."""
    probe = Clearance(scene, horizon_m=0.1)
    qpos = scene.model.key_qpos[0].copy()
    worst, where = np.inf, -1
    for k in range(0, len(q), every):
        qpos[np.asarray(scene.qpos_adr)] = q[k]
        found = probe.measure(qpos)
        dist = found.dist_m[found.kind == ARM_ARM]
        if dist.size and dist.min() < worst:
            worst, where = float(dist.min()), k
    return worst, where


@pytest.fixture(scope="module")
def without() -> tuple[Scenario, Rollout]:
    s = crowded("controller.avoidance=null", "duration=6.0")
    return s, simulate(s)


@pytest.fixture(scope="module")
def posed(without: tuple[Scenario, Rollout]) -> tuple[Avoidance, np.ndarray, np.ndarray]:
    """The crowded scene's avoidance at t = 2.5 s of the run without it (arms 3 and 4
    within a few cm, every wrist near the payload), its rows formed; the joint angles and
    the payload's pose."""
    s, rollout = without
    k = int(np.searchsorted(rollout.series["t"], 2.5))
    q = rollout.series["q"][k]
    scene = build_scene_checked(s)
    pos, quat = payload_world_pose(rollout, scene)
    pose = np.concatenate([pos[k], quat[k]])
    avoidance = Avoidance(scene, Damper(), s.arms.velocity_limits)
    avoidance.rows(q, pose)
    return avoidance, q, pose


def test_without_avoidance_two_arms_interpenetrate(without: tuple[Scenario, Rollout]) -> None:
    s, rollout = without
    assert rollout.status == "completed"
    start, _ = min_arm_clearance(build_scene_checked(s), rollout.series["q"][:1])
    worst, _ = min_arm_clearance(build_scene_checked(s), rollout.series["q"])
    # measured: 56 mm apart at t = 0, then 38 mm deep (arm 3 link 5 into arm 4 link 3)
    assert start > 0.01
    assert worst < -0.01


@pytest.mark.parametrize(("grasp", "every_row"), [("point", False), ("rigid", True)])
def test_the_compiled_rows_are_the_bindings_rows(
    without: tuple[Scenario, Rollout], grasp: str, every_row: bool
) -> None:
    """One compiled call through MuJoCo's C API (Avoidance.compiled) senses what the
    bindings' calls sense (Clearance.measure), to the bit: every row, slot, kept pair,
    multiplier's source and sensed distance, every 7th period of the crowded run without
    avoidance (it interpenetrates from 2.7 s: negative distances too), then 60 of its
    states in random order (the tracked pairs' anchor set anew). Each arm limited to 3
    rows, so that the nearest pairs are chosen; or (``every_row``) with 64 rows and speed
    limits of 1000 rad/s, so that every pair within the influence distance is a row."""
    s, rollout = without
    scene = build_scene_checked(crowded("controller.avoidance=null", f"payload.grasp={grasp}"))
    pos, quat = payload_world_pose(rollout, scene)
    damper, limits = (
        (Damper(max_rows=64), (-1e3, 1e3))
        if every_row
        else (Damper(max_rows=3), s.arms.velocity_limits)
    )
    compiled, bindings = (Avoidance(scene, damper, limits) for _ in range(2))
    assert compiled.compiled is not None
    bindings.compiled = None
    rows_seen = negative = 0
    shuffled = np.random.default_rng(3).permutation(len(pos))[:60]
    for k in [*range(0, len(pos), 7), *shuffled]:
        pose = np.concatenate([pos[k], quat[k]])
        ours, theirs = (a.rows(rollout.series["q"][k], pose) for a in (compiled, bindings))
        for name in ("a", "b", "count"):
            np.testing.assert_array_equal(getattr(ours, name), getattr(theirs, name))
        for name in ("keys", "source", "min_dist_m"):
            np.testing.assert_array_equal(getattr(compiled, name), getattr(bindings, name))
        rows_seen += int(ours.count.sum())
        negative += bool((compiled.min_dist_m < 0.0).any())
    assert rows_seen > (20_000 if every_row else 400) and negative > 5


def with_every_row(avoidance: Avoidance) -> Avoidance:
    """The same scene's avoidance with joint-speed limits of 1000 rad/s and 64 rows an
    arm: every pair within the influence distance gets its row."""
    return Avoidance(avoidance.scene, Damper(max_rows=64), (-1e3, 1e3))


@pytest.mark.parametrize("every_row", [False, True])
def test_rows_are_mujocos_point_jacobians(
    posed: tuple[Avoidance, np.ndarray, np.ndarray], every_row: bool
) -> None:
    """Each row between two arms is ``+-n^T J_p`` with ``J_p`` MuJoCo's ``mj_jac`` at the
    closest point, with half the damper's bound; against the payload ``n^T (J_p - J_P)``,
    ``J_P`` the ``mj_jac`` of the flange site carried by the flange (a point grasp), with
    the whole bound. A row that no joint speed within the limits can break is left out
    (``every_row``: limits of 1000 rad/s and 64 rows an arm, so that none is)."""
    avoidance, q, pose = posed
    if every_row:
        avoidance = with_every_row(avoidance)
    rows = avoidance.rows(q, pose)
    found = avoidance.clearance.measure(avoidance.qpos)
    model, data = avoidance.clearance.model, avoidance.clearance.data
    mujoco.mj_comPos(model, data)
    jacp, jac_site = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    speed_min, speed_max = avoidance.speed_limits_rad_s
    checked, left_out = {ARM_ARM: 0, ARM_PAYLOAD: 0}, 0
    for k in np.flatnonzero(found.dist_m < 0.1):
        for side, sign in ((0, 1.0), (1, -1.0))[: 2 if found.kind[k] == ARM_ARM else 1]:
            arm, geom = found.arm[k, side], found.geom[k, side]
            body = int(model.geom_bodyid[geom])
            mujoco.mj_jac(model, data, jacp, None, found.point_m[k, side], body)
            expected = sign * found.normal[k] @ jacp[:, avoidance.dof_adr[arm]]
            # by hand: xi (d - d_s) / (d_i - d_s), xi = 1 m/s, d_s = 10 mm, d_i = 0.1 m,
            # halved between two arms
            bound = (found.dist_m[k] - 0.01) / (0.10 - 0.01)
            if found.kind[k] == ARM_PAYLOAD:
                mujoco.mj_jacSite(model, data, jac_site, None, avoidance.scene.flange_site_ids[arm])
                expected -= found.normal[k] @ jac_site[:, avoidance.dof_adr[arm]]
            elif found.kind[k] == ARM_ARM:
                bound *= 0.5
            slots = np.flatnonzero((avoidance.keys[arm] == found.geom[k]).all(axis=1))
            if np.maximum(expected * speed_min, expected * speed_max).sum() <= bound:
                assert slots.size == 0  # no speed within the limits breaks it
                left_out += 1
                continue
            if slots.size == 0:
                assert rows.count[arm] == avoidance.damper.max_rows  # beyond its nearest
                continue
            np.testing.assert_allclose(rows.a[arm, slots[0]], expected, rtol=0, atol=1e-12)
            assert rows.b[arm, slots[0]] == pytest.approx(bound, abs=1e-15)
            checked[found.kind[k]] = checked.get(found.kind[k], 0) + 1
    assert sum(checked.values()) == rows.count.sum()
    if every_row:  # measured: 135 rows between arms, 16 against the payload, 1 against a
        # pedestal; 9 rows of a zero Jacobian (a wrist about its own spoke's end) left out
        assert checked[ARM_ARM] >= 100 and checked[ARM_PAYLOAD] >= 8
    else:  # measured: 51 rows between arms kept; 72 left out, every one against the payload
        assert checked[ARM_ARM] >= 40 and left_out >= 40


def test_rows_predict_the_distance_rate(posed: tuple[Avoidance, np.ndarray, np.ndarray]) -> None:
    """Moving arm i by ``h x`` (and the payload with its grasp point: the point grasp's
    model) changes the pair's MuJoCo distance at the rate ``-a x``: every row, between arms
    and against the payload."""
    avoidance, q, _ = posed
    avoidance, pose = with_every_row(avoidance), posed[2]
    rows = avoidance.rows(q, pose)
    model, data = avoidance.clearance.model, avoidance.clearance.data
    qpos_adr = avoidance.qpos_adr
    data.qpos[:] = avoidance.qpos
    mujoco.mj_kinematics(model, data)
    grasp_m = data.site_xpos[avoidance.scene.flange_site_ids].copy()
    rng = np.random.default_rng(0)
    h = 1e-5
    worst, scale = 0.0, 0.0
    for arm in np.flatnonzero(rows.count):
        for slot in range(rows.count[arm]):
            g1, g2 = avoidance.keys[arm, slot]
            x = rng.standard_normal(7)
            dist = []
            for step in (h, -h):
                qpos = avoidance.qpos.copy()
                qpos[qpos_adr[arm]] = q[arm] + step * x
                data.qpos[:] = qpos
                mujoco.mj_kinematics(model, data)
                site = data.site_xpos[avoidance.scene.flange_site_ids[arm]].copy()
                data.qpos[avoidance.payload_qpos][:3] += site - grasp_m[arm]
                mujoco.mj_kinematics(model, data)
                dist.append(mujoco.mj_geomDistance(model, data, g1, g2, 0.2, None))
            rate = (dist[0] - dist[1]) / (2 * h)
            worst = max(worst, abs(rate + rows.a[arm, slot] @ x))
            scale = max(scale, abs(rate))
    # measured 6.0e-6 m/s of rates up to 1.7 m/s, the same at h = 1e-6: the tolerance of
    # the closest points MuJoCo's convex solver returns, not the finite difference's
    assert worst < 1e-5 * scale


def test_method_qp_takes_the_same_rows(posed: tuple[Avoidance, np.ndarray, np.ndarray]) -> None:
    """``method: qp`` solves each arm's QP (12) with its damper rows exactly (daqp): its
    point meets the rows and is a KKT point with its multipliers."""
    avoidance, q, pose = posed
    rows = avoidance.rows(q, pose)
    n = len(q)
    jac = avoidance.scene.flange_jacobians(avoidance.clearance.data)
    rng = np.random.default_rng(1)
    u = 0.05 * rng.standard_normal((n, 3))
    lo, hi = velocity_bounds(q, -1.5, 1.5, -0.7, 0.7, 7.0)
    qps = ArmQPs(jac, u, lo, hi, rows=rows)
    solver = ExactQPSolver(n)
    x = solver.solve(qps, 1e-3)
    for i in np.flatnonzero(rows.count):
        a, b = rows.arm(i)
        x_ref, _, mu_ref = solve_exact_rows(jac[i], u[i], lo[i], hi[i], a, b)
        assert x_ref is not None and mu_ref is not None
        np.testing.assert_array_equal(x[i], x_ref)
        rows_i = (a, b, solver.mu[i, : len(b)])
        res = kkt_residuals(jac[i], u[i], lo[i], hi[i], x[i], solver.lam[i], None, rows_i)
        assert max(res["primal"], res["dual"], res["complementarity"]) < 1e-10


@pytest.mark.slow
def test_with_avoidance_the_crowded_arms_keep_their_distance() -> None:
    """crowded8 as shipped (avoidance on): the clearance stays at least the safety distance
    less 1 mm, and the tracking error within 1e-3 m, over the whole 10 s run."""
    s = crowded()
    assert s.controller.avoidance is not None
    rollout = simulate(s)
    assert rollout.status == "completed"
    worst, _ = min_arm_clearance(build_scene_checked(s), rollout.series["q"], every=5)
    summary = summarize(rollout)
    # measured with safety_m = 0.01: 9.9 mm (arm 3 link 5, arm 4 link 3, t = 2.7 s)
    assert worst >= s.controller.avoidance.safety_m - 1e-3
    assert summary["tracking_error_max_m"] <= 1e-3
    assert rollout.series["avoidance_rows"].max() >= 1


@pytest.mark.slow
def test_in_physics_the_crowded_arms_push_without_avoidance_and_not_with_it() -> None:
    """crowded8 in physics mode with contacts on, 6 s: the paper's scheme presses two links
    together (a contact force, and tracking worse than 1e-3 m); with the rows, no contact."""
    off = summarize(simulate(crowded("mode=physics", "duration=6.0", "controller.avoidance=null")))
    on = summarize(simulate(crowded("mode=physics", "duration=6.0")))
    # measured: 150 N, 5.3e-3 m without; 0 N, 11.8 mm, 2.3e-4 m with (t >= 3 s)
    assert off["contact_force_max_n"] > 10.0
    assert off["tracking_error_max_m"] > 1e-3
    assert on["contact_force_max_n"] == 0.0
    assert on["arm_clearance_min_m"] >= 0.012 - 1e-3
    assert on["tracking_error_max_m"] <= 1e-3
