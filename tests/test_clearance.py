"""Clearance (iiwa_coop.world.clearance) against MuJoCo's own distance query, geom pair by
geom pair: the pairs that count are enumerated here from the geoms' owners, independently of
the module's collision filters."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import mujoco
import numpy as np
import pytest
import yaml

from iiwa_coop.config import load_scenario
from iiwa_coop.errors import UsageError
from iiwa_coop.run.sim import recorded_qpos, simulate
from iiwa_coop.world.arm import ARM_DOF, HARDWARE_JOINT_LIMITS_RAD
from iiwa_coop.world.clearance import (
    ARM_ARM,
    ARM_PAYLOAD,
    ARM_PEDESTAL,
    CLEARANCE_HORIZON_M,
    Clearance,
    counted_pairs,
)
from iiwa_coop.world.scene import WELDED_LINKS, SceneConfig, build_scene

N_ARMS = 6


@pytest.fixture(scope="module")
def crowded():
    """Six arms on a ring of 0.6 m (bases 0.6 m apart), a hub payload: random joint
    angles put links of neighbouring arms into one another and into the payload."""
    q0 = np.random.default_rng(3).normal(1.0, 0.1, size=(N_ARMS, ARM_DOF))
    scene = build_scene(SceneConfig(arm_count=N_ARMS, initial_joints_rad=q0, ring_radius_m=0.6))
    return scene, Clearance(scene)


@pytest.fixture(scope="module")
def crowded_box():
    """:func:`crowded` with a box payload (0.5 x 0.4 x 0.1 m): a box against the cylinders
    that the broad phase takes as capsules."""
    q0 = np.random.default_rng(3).normal(1.0, 0.1, size=(N_ARMS, ARM_DOF))
    config = SceneConfig(
        arm_count=N_ARMS, initial_joints_rad=q0, ring_radius_m=0.6, payload_shape="box",
        payload_size_m=(0.5, 0.4, 0.1),
    )  # fmt: skip
    scene = build_scene(config)
    return scene, Clearance(scene)


def _owner(model: mujoco.MjModel, g: int) -> tuple[str, int, str]:
    """('arm', arm, link) / ('payload', -1, '') / ('pedestal', -1, '') / ('other', -1, '')."""
    body = model.body(model.geom_bodyid[g]).name
    if body.startswith("arm"):
        head, link = body.split("/")
        return "arm", int(head[3:]) - 1, link
    if body == "payload":
        return "payload", -1, ""
    if model.geom(g).name.startswith("pedestal"):
        return "pedestal", -1, ""
    return "other", -1, ""


def _truth(model, data, horizon_m):
    """Per pair of arms, per arm with the payload and with the pedestals: the smallest
    ``mj_geomDistance`` (distmax = horizon) over the geom pairs that count, and its pair."""
    owners = [_owner(model, g) for g in range(model.ngeom)]
    static = model.body_weldid[model.geom_bodyid] == 0
    arm_arm, arm_payload, arm_pedestal = {}, {}, {}
    fromto = np.zeros(6)
    for g1, (k1, a1, link1) in enumerate(owners):
        if k1 != "arm":
            continue
        for g2, (k2, a2, _) in enumerate(owners):
            if static[g1] and static[g2]:
                continue  # two bodies fixed to the world
            if k2 == "arm" and a2 > a1:
                table, key = arm_arm, (a1, a2)
            elif k2 == "payload" and link1 not in WELDED_LINKS:
                table, key = arm_payload, a1
            elif k2 == "pedestal":
                table, key = arm_pedestal, a1
            else:
                continue
            d = mujoco.mj_geomDistance(model, data, g1, g2, horizon_m, fromto)
            if d < table.get(key, (horizon_m,))[0]:
                table[key] = (d, (g1, g2), fromto.copy())
    return arm_arm, arm_payload, arm_pedestal


def _random_state(scene, rng, data, k):
    """Even ``k``: random joints within the hardware ranges; odd: the home joints moved by
    0.2 rad (std). The payload moved by 0.05 m (std) from home."""
    home = scene.model.key("home").qpos
    data.qpos[:] = home
    if k % 2 == 0:
        limit = HARDWARE_JOINT_LIMITS_RAD * rng.uniform(0.2, 1.0)
        data.qpos[scene.qpos_adr] = rng.uniform(-limit, limit, size=(N_ARMS, ARM_DOF))
    else:
        data.qpos[scene.qpos_adr] = home[scene.qpos_adr] + rng.normal(0.0, 0.2, (N_ARMS, ARM_DOF))
    data.qpos[:3] += rng.normal(0.0, 0.05, 3)
    mujoco.mj_kinematics(scene.model, data)


@pytest.mark.parametrize("payload", ["crowded", "crowded_box"])
def test_clearance_equals_mj_geomDistance(payload, request):
    """20 random states: every pair's clearance equals the smallest mj_geomDistance over
    its geom pairs to 1e-9 m, and the module's closest pair of geoms is at that distance,
    with the closest points of mj_geomDistance's segment; the pairs come in the order of
    their geom ids. Several states interpenetrate. A hub payload and a box."""
    scene, clearance = request.getfixturevalue(payload)
    data = mujoco.MjData(scene.model)
    rng = np.random.default_rng(0)
    penetrating = np.zeros(3, int)
    h = clearance.horizon_m
    pairs = [tuple(p) for p in clearance.arm_pairs]
    for k in range(20):
        _random_state(scene, rng, data, k)
        found = clearance.measure(data.qpos)
        codes = found.geom[:, 0] * scene.model.ngeom + found.geom[:, 1]
        assert np.all(np.diff(codes) > 0)
        arm_arm, arm_payload, arm_pedestal = _truth(scene.model, data, h)
        cases = [
            (arm_arm, clearance.arm_arm_m, clearance.arm_arm_geoms, pairs),
            (arm_payload, clearance.arm_payload_m, clearance.arm_payload_geoms, range(N_ARMS)),
            (arm_pedestal, clearance.arm_pedestal_m, clearance.arm_pedestal_geoms, range(N_ARMS)),
        ]
        for truth, measured, geoms, keys in cases:
            assert set(truth) <= set(keys)
            for slot, key in enumerate(keys):
                d_true = truth.get(key, (h,))[0]
                assert measured[slot] == pytest.approx(d_true, abs=1e-9), key
                if d_true < h:
                    g1, g2 = geoms[slot]
                    fromto = np.zeros(6)
                    d = mujoco.mj_geomDistance(scene.model, data, g1, g2, h, fromto)
                    assert d == pytest.approx(d_true, abs=1e-9)
                else:
                    assert np.all(geoms[slot] == -1)
        penetrating += [
            clearance.arm_arm_m.min() < 0,
            clearance.arm_payload_m.min() < 0,
            clearance.arm_pedestal_m.min() < 0,
        ]
    assert np.all(penetrating >= 3), penetrating


def _random_states(scene, rows, seed):
    """(rows, nq) random states of ``scene`` (:func:`_random_state`), row 7 not finite."""
    rng, data = np.random.default_rng(seed), scene.make_data()
    states = []
    for k in range(rows):
        _random_state(scene, rng, data, k)
        states.append(data.qpos.copy())
    qpos = np.array(states)
    qpos[7, 3] = np.nan
    return qpos


def test_the_compiled_rows_are_measure_state_by_state(crowded, monkeypatch):
    """measure_rows by its compiled call through MuJoCo's C API, on 60 random states of the
    crowded scene, one of them not finite, equals measure() state by state, to the bit:
    asked for row by row, and without the C API."""
    from iiwa_coop.world import clearance as clearance_module

    scene, clearance = crowded
    qpos = _random_states(scene, 60, 11)
    compiled = clearance.measure_rows(qpos, compiled=True)
    row_by_row = clearance.measure_rows(qpos, compiled=False)
    monkeypatch.setattr(clearance_module, "c_api_problem_once", lambda: "row by row")
    without_c_api = clearance.measure_rows(qpos, compiled=True)
    assert np.isnan(compiled[0][7]).all() and (compiled[1] < 0.0).any()
    for a, b, c in zip(compiled, row_by_row, without_c_api, strict=True):
        np.testing.assert_array_equal(a, b, strict=True)
        np.testing.assert_array_equal(a, c, strict=True)


def test_short_series_are_measured_row_by_row_until_their_kernel_pays(crowded, monkeypatch):
    """Left to choose, measure_rows and minima take their compiled kernel where it is
    compiled already, or once the process has measured ROWS_BEFORE_COMPILING rows row by
    row with the series at hand; before, row by row (a short first run does not pay the
    compile, many short ones pay it once). The same numbers either way."""
    from iiwa_coop.world import clearance as clearance_module

    scene, clearance = crowded
    qpos = _random_states(scene, 12, 13)
    expected = clearance.measure_rows(qpos, compiled=True), clearance.minima(qpos, compiled=True)
    states_measured = []
    measure = Clearance.measure
    monkeypatch.setattr(
        Clearance, "measure", lambda self, q: states_measured.append(q) or measure(self, q)
    )

    def both_ways(rows_by_state):
        states_measured.clear()
        rows, minima = clearance.measure_rows(qpos), clearance.minima(qpos)
        assert len(states_measured) == rows_by_state
        assert minima == expected[1]
        for a, b in zip(expected[0], rows, strict=True):
            np.testing.assert_array_equal(a, b, strict=True)

    both_ways(0)  # compiled in this process
    monkeypatch.setattr(clearance_module, "is_compiled", lambda kernel, args: False)
    monkeypatch.setattr(clearance_module, "_rows_measured_row_by_row", 0)
    monkeypatch.setattr(clearance_module, "ROWS_BEFORE_COMPILING", 3 * len(qpos))
    both_ways(2 * 11)  # each finite state twice: the series, and the minima's series
    assert clearance_module._rows_measured_row_by_row == 2 * len(qpos)
    both_ways(0)  # 12 more rows reach the 36


@pytest.fixture(scope="module")
def spaced():
    """:func:`crowded` on a ring of 0.7 m: the arms at their start neither touch one another
    nor the payload; swung by 0.1 rad they come in and out of one another."""
    q0 = np.random.default_rng(3).normal(1.0, 0.1, size=(N_ARMS, ARM_DOF))
    scene = build_scene(SceneConfig(arm_count=N_ARMS, initial_joints_rad=q0, ring_radius_m=0.7))
    return scene, Clearance(scene)


def _swept_path(scene, rng, rows, swing_rad):
    """(rows, nq) a smooth path of the whole scene: each joint swings about its start by up
    to ``swing_rad``, a few times over the path, and the payload drifts by 0.02 m."""
    t = np.linspace(0.0, 1.0, rows)[:, None]
    n_q = N_ARMS * ARM_DOF
    phase = 2 * np.pi * (rng.uniform(0.5, 3.0, n_q) * t + rng.random(n_q))
    qpos = np.tile(scene.model.key("home").qpos, (rows, 1))
    qpos[:, scene.qpos_adr.ravel()] += rng.uniform(0.0, swing_rad, n_q) * np.sin(phase)
    qpos[:, :3] += 0.02 * np.sin(2 * np.pi * t * np.array([1.0, 2.0, 3.0]))
    return qpos


@pytest.mark.parametrize("swing_rad", [0.1, 0.3])
def test_minima_equal_the_series_minima(spaced, swing_rad):
    """Clearance.minima (bounds that skip pairs and rows) equals the minima of the whole
    series (measure_rows), to the bit, on smooth paths in and out of interpenetration:
    each kind's minimum, its row and column, and the rows with a negative distance; the
    rows not finite count for nothing; a horizon of 0.4 m as well."""
    from iiwa_coop.world.clearance import series_minima

    scene, clearance = spaced
    rng = np.random.default_rng(5)
    for _ in range(3):
        qpos = _swept_path(scene, rng, 1500, swing_rad)
        qpos[100:120] = np.nan
        expected = series_minima(clearance.measure_rows(qpos), clearance.horizon_m)
        assert 200 < expected.penetrating_rows < 1450, expected
        assert clearance.minima(qpos, compiled=True) == expected
    q0 = np.random.default_rng(3).normal(1.0, 0.1, size=(N_ARMS, ARM_DOF))
    config = SceneConfig(arm_count=N_ARMS, initial_joints_rad=q0, ring_radius_m=0.9)
    wide_scene = build_scene(config)  # arms 0.18 m apart at the start
    wide = Clearance(wide_scene, horizon_m=0.4)  # a minimum beyond the default anchor's 0.15 m
    qpos = _swept_path(wide_scene, rng, 300, 0.05)
    expected = series_minima(wide.measure_rows(qpos), wide.horizon_m)
    assert 0.15 < expected.min_m[0] < wide.horizon_m, expected
    assert wide.minima(qpos, compiled=True) == expected
    far = np.tile(scene.model.key("home").qpos, (3, 1))  # the start: nothing interpenetrates
    expected = series_minima(clearance.measure_rows(far), clearance.horizon_m)
    assert expected.penetrating_rows == 0 and 0.0 < expected.min_m[1] < clearance.horizon_m
    assert clearance.minima(far, compiled=True) == expected
    assert clearance.minima(far[:0], compiled=True).min_m == (None, None, None)


def test_the_minima_bounds_hold(spaced):
    """The bounds that Clearance.minima skips by, against mj_geomDistance (distmax 1 m) at
    pairs of states 0.02 to 0.3 rad apart: for every counted geom pair, the distance moves
    by at most the first geom's motion in the second's frame (_distance_moved of the two
    relative poses), and by at most the two geoms' motions in the world frame."""
    from iiwa_coop.world.clearance import _distance_moved, _moved, _relative_pose_into

    scene, clearance = spaced
    model, data = clearance.model, mujoco.MjData(clearance.model)
    rbound, rng = model.geom_rbound, np.random.default_rng(9)
    counted = np.flatnonzero(model.geom_contype != 0)
    pairs = [
        (g1, g2) for g1 in counted for g2 in counted
        if clearance.geom_arm[g1] >= 0 and clearance.geom_arm[g1] != clearance.geom_arm[g2]
    ]  # fmt: skip
    worst = {"relative": 0.0, "world": 0.0}
    for step in [0.02, 0.05, 0.1, 0.3] * 3:
        start = scene.model.key("home").qpos.copy()
        start[scene.qpos_adr.ravel()] += rng.normal(0.0, 0.15, N_ARMS * ARM_DOF)
        end = start.copy()
        end[scene.qpos_adr.ravel()] += rng.normal(0.0, step, N_ARMS * ARM_DOF)
        end[:3] += rng.normal(0.0, step / 5, 3)
        poses, dist = [], []
        for qpos in (start, end):
            data.qpos[:] = qpos
            mujoco.mj_kinematics(model, data)
            poses.append((data.geom_xpos.copy(), data.geom_xmat.copy()))
            dist.append([mujoco.mj_geomDistance(model, data, *p, 1.0, None) for p in pairs])
        (pos0, mat0), (pos1, mat1) = poses
        change = np.abs(np.subtract(*dist))
        for (g1, g2), moved in zip(pairs, change, strict=True):
            rel0, rel1 = np.empty(12), np.empty(12)
            _relative_pose_into(pos0, mat0, g1, g2, rel0)
            _relative_pose_into(pos1, mat1, g1, g2, rel1)
            relative = _distance_moved(rel1, rel0, rbound[g1])
            world = _moved(pos1, mat1, pos0, mat0, g1, rbound) + _moved(
                pos1, mat1, pos0, mat0, g2, rbound
            )
            assert moved <= relative + 1e-6 and moved <= world + 1e-6, (g1, g2, moved)
            worst["relative"] = max(worst["relative"], moved / max(relative, 1e-12))
            worst["world"] = max(worst["world"], moved / max(world, 1e-12))
    assert min(worst.values()) > 0.5, worst  # the bounds are not vacuous


@pytest.mark.parametrize("n_contacts", [0, 1, 7, 3000])
def test_counted_pairs_are_each_pair_once_in_the_order_they_first_come(crowded, n_contacts):
    """Random contacts among the crowded scene's geoms, half of them repeated, in either
    order: each counted pair once, oriented, in the order of its first contact, with its
    kind, as a dict of the pairs seen gives them."""
    scene, clearance = crowded
    rng = np.random.default_rng(n_contacts)
    geoms = rng.integers(0, scene.model.ngeom, size=(n_contacts // 2 + 1, 2))
    contacts = np.concatenate([geoms, geoms[:, ::-1]])[rng.permutation(2 * len(geoms))]
    contacts = np.ascontiguousarray(contacts[:n_contacts], dtype=np.int32)  # MuJoCo's
    arm, payload = clearance.geom_arm, clearance._payload_geom
    expected: dict[tuple[int, int], int] = {}
    for g1, g2 in contacts.tolist():
        if arm[g1] < 0 or (arm[g2] >= 0 and arm[g2] < arm[g1]):
            g1, g2 = g2, g1
        if arm[g1] >= 0 and arm[g1] != arm[g2]:
            kind = ARM_ARM if arm[g2] >= 0 else (ARM_PAYLOAD if payload[g2] else ARM_PEDESTAL)
            expected.setdefault((g1, g2), kind)
    pairs, kinds = counted_pairs(contacts, arm, payload)
    assert [tuple(p) for p in pairs.tolist()] == list(expected)
    assert kinds.tolist() == list(expected.values())
    assert n_contacts < 1000 or len(expected) > 100  # many pairs, and repeats among them


def test_closest_points_and_normal(crowded):
    """Each contact's two points are mj_geomDistance's segment for its geom pair, 1e-9 m
    apart from it; the normal is the unit vector from the first point to the second
    (outward of the first geom: for interpenetrating geoms it points back)."""
    scene, clearance = crowded
    data = mujoco.MjData(scene.model)
    rng = np.random.default_rng(1)
    checked = 0
    for k in range(10):
        _random_state(scene, rng, data, k)
        found = clearance.measure(data.qpos)
        for (g1, g2), d, points, normal in zip(
            found.geom, found.dist_m, found.point_m, found.normal, strict=True
        ):
            fromto = np.zeros(6)
            d_true = mujoco.mj_geomDistance(scene.model, data, g1, g2, clearance.horizon_m, fromto)
            if abs(d - d_true) > 1e-9:
                continue  # a second contact of a pair with several (not its closest)
            np.testing.assert_allclose(points.ravel(), fromto, atol=1e-9)
            assert np.linalg.norm(normal) == pytest.approx(1.0, abs=1e-12)
            np.testing.assert_allclose(points[1] - points[0], d * normal, atol=1e-9)
            checked += 1
    assert checked >= 50


def test_far_pairs_not_recorded():
    """Ten arms on the default ring: a pair is recorded only if its bases are within twice
    the arm's reach plus the horizon (2.77 m): on a ring of 3 m, only neighbours."""
    q0 = np.full((10, ARM_DOF), 1.0)
    scene = build_scene(SceneConfig(arm_count=10, initial_joints_rad=q0, ring_radius_m=3.0))
    pairs = Clearance(scene).arm_pairs
    gap = np.abs(pairs[:, 1] - pairs[:, 0])
    assert len(pairs) == 10 and set(np.minimum(gap, 10 - gap)) == {1}  # chords 1.85, 3.53 m


def test_same_whatever_the_run_s_contacts(crowded):
    """The clearance does not depend on whether the run's own model has contacts on: the
    probe of a contacts-on scene measures what the probe of a contacts-off scene does."""
    scene_off, clearance_off = crowded
    config = replace(scene_off.config, contacts=True)
    clearance_on = Clearance(build_scene(config))
    data = mujoco.MjData(scene_off.model)
    rng = np.random.default_rng(2)
    for k in range(6):
        _random_state(scene_off, rng, data, k)
        clearance_on.measure(data.qpos)
        clearance_off.measure(data.qpos)
        for attr in ("arm_arm_m", "arm_payload_m", "arm_pedestal_m"):
            np.testing.assert_array_equal(getattr(clearance_on, attr), getattr(clearance_off, attr))


SCENARIOS = Path(__file__).parents[1] / "scenarios"
SHIPPED = sorted(p.stem for p in SCENARIOS.glob("*.yaml"))


def _pairs_within(model, data, g1, g2, limit_m):
    """The geom pairs of ``g1`` x ``g2`` whose bounding spheres are within ``limit_m``."""
    centre_gap = np.linalg.norm(data.geom_xpos[g1][:, None] - data.geom_xpos[g2][None], axis=-1)
    near = centre_gap - model.geom_rbound[g1][:, None] - model.geom_rbound[g2][None] < limit_m
    return [(int(g1[a]), int(g2[b])) for a, b in np.argwhere(near)]


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["kinematic", "physics"])
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_scenario_keeps_the_safety_distance(name, mode):
    """Each shipped scenario as shipped (contacts on in physics mode), run in each mode for
    its whole duration, replayed at 100 recorded instants through mj_geomDistance (every
    pair of geoms of two arms, and of an arm and the payload but links 6, 7, whose bounding
    spheres come within 0.1 m): no pair is ever closer than physics.safety_distance
    (0.01 m)."""
    s, _ = load_scenario(SCENARIOS / f"{name}.yaml", [f"mode={mode}"])
    every = round(s.duration / s.control_dt / 100)
    s, _ = load_scenario(
        SCENARIOS / f"{name}.yaml", [f"mode={mode}", f"output.record_every={every}"]
    )
    assert s.physics.contacts == "all"
    rollout = simulate(s)
    assert rollout.status == "completed"
    scene = rollout.scene
    model, data = scene.model, mujoco.MjData(scene.model)
    owners = [_owner(model, g) for g in range(model.ngeom)]
    arm_geoms = [
        np.array([g for g, (k, a, _) in enumerate(owners) if k == "arm" and a == i])
        for i in range(scene.n_arms)
    ]
    grasp_free = [
        np.array([g for g in geoms if owners[g][2] not in WELDED_LINKS]) for geoms in arm_geoms
    ]
    payload = np.array([g for g, (k, _, _) in enumerate(owners) if k == "payload"])
    smallest = {"arm": np.inf, "payload": np.inf}
    for qpos in recorded_qpos(rollout, scene):
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        base = data.xpos[[model.body(f"arm{i + 1}/link0").id for i in range(scene.n_arms)]]
        for i in range(scene.n_arms):
            for j in range(i + 1, scene.n_arms):
                if np.linalg.norm(base[i] - base[j]) > 3.0:  # beyond two arms' reach
                    continue
                for g1, g2 in _pairs_within(model, data, arm_geoms[i], arm_geoms[j], 0.1):
                    d = mujoco.mj_geomDistance(model, data, g1, g2, 0.1, None)
                    smallest["arm"] = min(smallest["arm"], d)
            for g1, g2 in _pairs_within(model, data, grasp_free[i], payload, 0.1):
                d = mujoco.mj_geomDistance(model, data, g1, g2, 0.1, None)
                smallest["payload"] = min(smallest["payload"], d)
    safety = s.physics.safety_distance
    assert smallest["arm"] >= safety and smallest["payload"] >= safety, smallest


@pytest.mark.parametrize(
    "name, overrides",
    [
        ("crowded8", ["duration=2.0", "controller.avoidance=null"]),
        ("circle10", ["mode=kinematic", "duration=2.0", "seed=4", "controller.k=0"]),
    ],
)
def test_a_sweep_s_summary_equals_the_run_s(name, overrides):
    """A sweep's run with ``keep: summary`` measures only the clearance's minima
    (Clearance.minima); its summary equals that of the same run with the whole series,
    every figure but the timings: crowded8 without its avoidance (arms within 25 to 30 mm of
    one another and of the payload) and circle10 from a seed whose arm 1.6 mm from a
    pedestal is the closest pair."""
    from iiwa_coop.arms.plugins import plugin_policy
    from iiwa_coop.run.runner import run_scenario
    from iiwa_coop.sweep.execute import run_task
    from iiwa_coop.sweep.spec import TIMING_METRICS

    s, _ = load_scenario(SCENARIOS / f"{name}.yaml", overrides)
    whole = run_scenario(s, write=False).metrics
    base = yaml.safe_load((SCENARIOS / f"{name}.yaml").read_text())
    run = {"id": "0000", "set": overrides}
    line = run_task(base, run, "summary", plugin_policy())
    assert line["status"] == "completed", line

    def untimed(metrics):
        return {k: v for k, v in metrics.items() if k not in TIMING_METRICS}

    assert untimed(line["metrics"]) == untimed(whole)
    assert whole["arm_payload_clearance_min_m"] < CLEARANCE_HORIZON_M
    with pytest.raises(UsageError, match="clearance_series"):  # a run folder needs the series
        run_scenario(s, clearance_series=False)
