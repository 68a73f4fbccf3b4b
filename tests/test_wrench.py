"""Weld wrenches on the payload and their internal part, against closed forms.

Truths: the null space of an explicitly built grasp matrix (numpy's pinv); static
equilibrium of a bare MuJoCo box held by welds to fixed (mocap) sites: a cantilever (one
weld carries the weight and its moment), a squeeze and a twist (the internal force and
torque are the welds' own along the line), nothing at rest without gravity; and Newton's
law on the payload of a real run: the welds' resultant is ``m (a - g)``, ``a`` from finite
differences of the recorded payload positions.
"""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest

from iiwa_coop.config import parse_scenario
from iiwa_coop.results.metrics import GRAVITY_M_S2
from iiwa_coop.run.sim import simulate
from iiwa_coop.world.wrench import (
    internal_wrench,
    resultant,
    solve_psd_into,
    weld_first_rows,
    weld_wrenches_into,
)
from tests.conftest import load_raw

MASS_KG = 2.0
HALF_LENGTH_M = 0.3


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _grasp_matrix(offset: np.ndarray, rigid: bool) -> np.ndarray:
    """G = [G_1 ... G_N], G_i = [[I, 0], [[r_i]x, I]] (rigid) or [[I], [[r_i]x]] (point)."""
    blocks = []
    for r in offset:
        if rigid:
            blocks.append(np.block([[np.eye(3), np.zeros((3, 3))], [_skew(r), np.eye(3)]]))
        else:
            blocks.append(np.vstack([np.eye(3), _skew(r)]))
    return np.hstack(blocks)


@pytest.mark.parametrize("rigid", [True, False])
@pytest.mark.parametrize("n_arms", [1, 2, 3, 7])
def test_internal_wrench_is_the_null_space_projection(rigid, n_arms):
    rng = np.random.default_rng(n_arms)
    for _ in range(20):
        offset = rng.normal(size=(n_arms, 3))
        wrench = rng.normal(size=(n_arms, 6))
        if not rigid:
            wrench[:, 3:] = 0.0
        g = _grasp_matrix(offset, rigid)
        w = (wrench if rigid else wrench[:, :3]).ravel()
        expected = ((np.eye(len(w)) - np.linalg.pinv(g) @ g) @ w).reshape(n_arms, -1)
        got = internal_wrench(wrench, offset, rigid)
        np.testing.assert_allclose(got[:, : expected.shape[1]], expected, atol=1e-12)
        if not rigid:
            assert np.all(got[:, 3:] == 0.0)
        np.testing.assert_allclose(resultant(wrench, offset), g @ w, atol=1e-12)
        # what the internal part moves is nothing
        np.testing.assert_allclose(resultant(got, offset), 0.0, atol=1e-12)


@pytest.mark.parametrize("rank", [1, 2, 3, 4, 5, 6])
def test_the_pivoted_cholesky_solves_every_consistent_psd_system(rank):
    """a = B B^T (6 x 6, rank 1..6), b = a z: the solution y meets a y = b (the same G^T y
    as numpy's least-norm one) to round-off."""
    rng = np.random.default_rng(rank)
    for _ in range(50):
        basis = rng.normal(size=(6, rank))
        a = basis @ basis.T
        b = a @ rng.normal(size=6)
        y = np.zeros(6)
        solve_psd_into(a.copy(), b.copy(), y)
        np.testing.assert_allclose(a @ y, b, atol=1e-10 * np.abs(b).max())
        np.testing.assert_allclose(basis.T @ y, basis.T @ np.linalg.pinv(a) @ b, atol=1e-9)


def test_internal_wrench_vectorises_over_time():
    rng = np.random.default_rng(5)
    offset, wrench = rng.normal(size=(4, 3, 3)), rng.normal(size=(4, 3, 6))
    stacked = internal_wrench(wrench, offset, True)
    for t in range(4):
        np.testing.assert_allclose(stacked[t], internal_wrench(wrench[t], offset[t], True))


def test_two_point_grasps_squeezing_along_their_line():
    """Two point grasps: the null space is the squeeze (e, -e), so the internal force is
    the half difference of the forces along the line, whatever else they carry."""
    e = np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])
    offset = np.array([-0.4 * e, 0.4 * e])
    share = np.array([0.3, -0.2, 9.81])
    wrench = np.zeros((2, 6))
    wrench[0, :3], wrench[1, :3] = share + 7.0 * e, share - 7.0 * e
    got = internal_wrench(wrench, offset, rigid=False)
    np.testing.assert_allclose(got[:, :3], [7.0 * e, -7.0 * e], atol=1e-12)


BARE_XML = """
<mujoco>
  <option timestep="0.001" gravity="0 0 {gravity}"/>
  <worldbody>
    <body name="left" mocap="true" pos="{left} 0 1"><site name="left"/></body>
    <body name="right" mocap="true" pos="{right} 0 1"><site name="right"/></body>
    <body name="payload" pos="0 0 1">
      <freejoint/>
      <geom type="box" size="0.3 0.1 0.02" mass="{mass}"/>
      <site name="grasp1" pos="-0.3 0 0"/>
      <site name="grasp2" pos="0.3 0 0"/>
    </body>
  </worldbody>
  <equality>
    <weld name="weld1" site1="left" site2="grasp1" torquescale="{torquescale}"/>
    <weld name="weld2" site1="right" site2="grasp2" torquescale="{torquescale}"/>
  </equality>
</mujoco>"""


def _bare_hold(
    squeeze_m: float = 0.0,
    twist_rad: float = 0.0,
    gravity: float = -GRAVITY_M_S2,
    torquescale: float = 1.0,
    welds: int = 2,
):
    """A 2 kg box held at both ends (x = -+0.3 m) by welds to fixed sites, moved in by
    ``squeeze_m`` and turned by -+``twist_rad`` about the x axis, settled for 3 s."""
    model = mujoco.MjModel.from_xml_string(
        BARE_XML.format(
            gravity=gravity,
            left=-HALF_LENGTH_M + squeeze_m,
            right=HALF_LENGTH_M - squeeze_m,
            mass=MASS_KG,
            torquescale=torquescale,
        )
    )
    data = mujoco.MjData(model)
    half = twist_rad / 2.0
    data.mocap_quat[0] = [np.cos(half), np.sin(half), 0.0, 0.0]
    data.mocap_quat[1] = [np.cos(half), -np.sin(half), 0.0, 0.0]
    if welds == 1:
        model.eq_active0[1] = 0
        data.eq_active[1] = 0
    for _ in range(3000):
        mujoco.mj_step(model, data)
    assert np.abs(data.qvel).max() < 1e-9  # static
    weld_ids = np.arange(welds)
    sites = np.array([model.site(f"grasp{i}").id for i in range(1, welds + 1)])
    payload = model.body("payload").id
    first = weld_first_rows(data, weld_ids)
    wrench = weld_wrenches_into(model, data, first, payload, sites, np.zeros((welds, 6)))
    offset = data.site_xpos[sites] - data.xpos[payload]
    return model, data, wrench, offset


def _weld_row_forces_on_payload(data: mujoco.MjData, weld: int) -> np.ndarray:
    """The translational force of ``weld`` on the payload from its efc rows (site2 is
    the payload's: the rows' Jacobian is J_site1 - J_site2, so the payload feels -f)."""
    rows = np.flatnonzero(data.efc_id[: data.nefc] == weld)
    rows = rows[data.efc_type[rows] == mujoco.mjtConstraint.mjCNSTR_EQUALITY]
    return -data.efc_force[rows[:3]]


def test_a_cantilever_weld_carries_the_weight_and_its_moment():
    """One weld at x = -0.3 m holds the box: force m g up, torque about the grasp point
    -(c - p) x m g, the moment of the weight about it (c, p where the soft weld let the box
    sag to, about 0.03 rad). A single grasp has no internal part."""
    model, data, wrench, offset = _bare_hold(welds=1)
    weight = np.array([0.0, 0.0, -MASS_KG * GRAVITY_M_S2])
    arm = data.xipos[model.body("payload").id] - data.site_xpos[model.site("grasp1").id]
    assert arm[0] == pytest.approx(HALF_LENGTH_M, rel=1e-3)
    np.testing.assert_allclose(wrench[0, :3], -weight, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(wrench[0, 3:], -np.cross(arm, weight), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(wrench[0, :3], _weld_row_forces_on_payload(data, 0), atol=1e-12)
    np.testing.assert_allclose(internal_wrench(wrench, offset, True), 0.0, atol=1e-9)


@pytest.mark.parametrize("torquescale", [1.0, 0.0], ids=["rigid", "point"])
def test_a_squeeze_is_internal_and_equals_the_weld_force_along_the_line(torquescale):
    _, data, wrench, offset = _bare_hold(squeeze_m=1e-4, torquescale=torquescale)
    along = np.array([_weld_row_forces_on_payload(data, k)[0] for k in (0, 1)])
    assert along[0] > 1.0 and along[1] == pytest.approx(-along[0], rel=1e-9)  # pushed in
    internal = internal_wrench(wrench, offset, torquescale == 1.0)
    np.testing.assert_allclose(internal[:, 0], along, rtol=1e-9)
    np.testing.assert_allclose(internal[:, 1:], 0.0, atol=1e-6 * abs(along[0]))
    total = resultant(wrench, offset)
    np.testing.assert_allclose(total[:3], [0.0, 0.0, MASS_KG * GRAVITY_M_S2], rtol=1e-6)


def test_a_twist_is_internal_torque():
    _, _, wrench, offset = _bare_hold(twist_rad=0.01)
    assert wrench[0, 3] > 0.1 and wrench[1, 3] == pytest.approx(-wrench[0, 3], rel=1e-9)
    internal = internal_wrench(wrench, offset, True)
    np.testing.assert_allclose(internal[:, 3], wrench[:, 3], rtol=1e-9)
    np.testing.assert_allclose(internal[:, :3], 0.0, atol=1e-6)
    np.testing.assert_allclose(internal[:, 4:], 0.0, atol=1e-6)


def test_at_rest_without_gravity_nothing_is_carried():
    _, _, wrench, offset = _bare_hold(gravity=0.0)
    assert np.abs(wrench).max() < 1e-12
    assert np.abs(internal_wrench(wrench, offset, True)).max() < 1e-12


def _tray_scenario(grasp: str) -> dict:
    raw = copy.deepcopy(load_raw("circle10"))
    raw |= {"duration": 1.0, "settle_time": 0.5}
    raw["arms"] = {**raw["arms"], "count": 4}
    raw["payload"] = {"mass": 3.0, "grasp": grasp, "shape": "box", "size": [0.6, 0.4, 0.02]}
    raw["topology"] = {"edges": [[1, 2], [2, 3], [3, 4], [4, 1]], "leaders": [1, 3]}
    raw["output"] = {"video": False, "plots": False}
    # Newton on the welds alone: no contact may push the tray (from circle10's random
    # start the tray's rim lies inside the arms' wrists)
    raw["physics"] = {"contacts": "none"}
    return raw


@pytest.mark.parametrize("grasp", ["point", "rigid"])
def test_the_welds_resultant_is_the_payloads_mass_times_its_acceleration(grasp):
    """Newton on a box tray carried around the circle: sum_i f_i = m (a - g), with ``a``
    the second difference of the recorded positions over the step each force acted in
    (row k's force is the one of the step that ended at t[k]; semi-implicit Euler)."""
    s, _ = parse_scenario(_tray_scenario(grasp))
    rollout = simulate(s)
    assert rollout.status == "completed" and rollout.mujoco_warnings == 0
    series, dt = rollout.series, s.timestep
    pos = series["payload_pos"]
    accel = (pos[2:] - 2.0 * pos[1:-1] + pos[:-2]) / dt**2  # of the step ending at row k
    force = series["weld_wrench"][2:, :, :3].sum(axis=1)
    expected = s.payload.mass * (accel - np.array([0.0, 0.0, -GRAVITY_M_S2]))
    scale = s.payload.mass * GRAVITY_M_S2
    assert np.abs(force - expected).max() < 1e-4 * scale
    np.testing.assert_allclose(
        np.linalg.norm(series["weld_wrench"][..., :3], axis=-1), series["weld_force"], rtol=1e-12
    )
    if grasp == "point":  # no torque rows: about the grasp point only rounding is left
        torque = np.linalg.norm(series["weld_wrench"][..., 3:], axis=-1)
        assert torque.max() < 1e-12 * series["weld_force"].max()
        assert np.all(series["internal_wrench"][..., 3:] == 0.0)
