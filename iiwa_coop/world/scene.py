"""The MuJoCo scene: N iiwa 7 arms on a ring, welded to one free payload (built with MjSpec).

Each arm is a fresh copy of ``assets/iiwa7/iiwa7.xml`` attached with the prefix ``arm{i}/``
(1-based) to a frame on a pedestal. Its base is yawed so that the flange, at the arm's initial
joints, reaches towards the ring's centre. The payload's grasp sites are put exactly at the
flanges' initial poses, so every weld holds at t = 0. Weld ``i`` (equality id ``weld_ids[i]``)
is a site-to-site ``mjEQ_WELD``; its torquescale is 0 for a point grasp, 1 for a rigid one.

Weight: the arms' links have gravcomp 1 (an iiwa's controller compensates its own links'
weight), the payload none: the welds carry its weight. Each arm's joint controller knows its
share of the load (KUKA's "load data": the payload's mass over N, at the flange) and adds
its gravity torque ``J_i^T (0, 0, m g / N)`` through a motor actuator on every joint,
``arm{i}/load{k}`` (:meth:`Scene.load_torques_into`). The KUKA torque limits clamp the sum
of the velocity servo's and the load torque on each joint (MuJoCo's joint
``actuatorfrcrange``); the servo keeps its own forcerange too.

The payload is the first body of the tree (its free joint is qpos 0..6, dofs 0..5), the arms
follow in order. This matters for speed: every weld couples the payload's dofs with one arm's,
and MuJoCo's sparse factorisation eliminates the highest dofs first, so a payload placed last
fills the constraint Hessian in (measured at N = 100: mj_step 7 ms instead of 0.66 ms).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal
from xml.etree import ElementTree

import mujoco
import numpy as np

from iiwa_coop.errors import ConfigError, IiwaCoopError
from iiwa_coop.jit import borrowing
from iiwa_coop.world.arm import ARM_DOF, ARM_XML_PATH, HARDWARE_JOINT_LIMITS_RAD, flange_poses

Grasp = Literal["point", "rigid"]
PayloadShape = Literal["hub", "box"]

PEDESTAL_HEIGHT_M = 0.3
PEDESTAL_RADIUS_M = 0.14
BASE_SPACING_M = 0.6  # least distance between neighbouring bases on the ring
GRASP_RING_MARGIN_M = 0.3  # default ring radius >= farthest flange reach + this
WELD_SOLREF = (0.004, 1.0)
WELD_SOLIMP = (0.99, 0.999, 0.001, 0.5, 2.0)
# Rigid welds: stiffer (time constant 2 timesteps of 1 ms, MuJoCo's least stable one, and a
# 10x smaller impedance gap 1 - d): measured on six arms holding a 2 kg tray, the gap is 9.6e-9 m
# (3.1e-7 m with the point welds' values) and 1.4e-6 m (1.6e-5 m) while position-only control
# fights through the welds with 179 N.
RIGID_WELD_SOLREF = (0.002, 1.0)
RIGID_WELD_SOLIMP = (0.999, 0.9999, 0.001, 0.5, 2.0)
WELD_TORQUESCALE_INDEX = 10  # eq_data[10] of a weld
# Contact bits (contype, conaffinity): arms (2, 2), the payload (4, 2), pedestals (8, 2), the
# floor (0, 6). Arm-arm, arm-payload, arm-pedestal and arm/payload-floor pairs collide; the
# links of one arm are kept apart by <exclude> pairs (MuJoCo leaves out parent and child
# itself), as are the payload and the links welded to it. With contacts off (SceneConfig's
# ``contacts``) every conaffinity but the floor's is 0: arms and payload touch the floor only.
# The pedestals' own contype bit, which nothing else's conaffinity has, keeps them in the
# world body's bounding-volume tree either way (MuJoCo leaves out a geom whose bits are 0).
ARM_CONTYPE = 2
PAYLOAD_CONTYPE = 4
PEDESTAL_CONTYPE = 8
FLOOR_CONAFFINITY = ARM_CONTYPE | PAYLOAD_CONTYPE
#: Each arm's links whose contact with the payload is the grasp.
WELDED_LINKS = ("link6", "link7")
PAYLOAD_SPOKE_RADIUS_M = 0.012
PAYLOAD_RIM_RADIUS_M = 0.018
#: Where the hub's rim joins the spokes, as a share of the spoke: halfway out, not at the
#: grasp points, where a rim runs through the arms' wrists (link 5, 0.126 m behind the
#: flange), by up to 27 mm on circle10.
PAYLOAD_RIM_AT = 0.5
MIN_PEDESTAL_HEIGHT_M = 0.05  # a box's rim sets each arm's pedestal height (at least this)
CAMERA_NAMES = ("overview", "top")


@dataclass(frozen=True, eq=False, kw_only=True)
class SceneConfig:
    """What the scene is built from, in the units its names carry. The scenario's schema
    (:mod:`iiwa_coop.config.schema`) has checked every value taken from a scenario; this
    checks only what it does not see: the start's array and ``ring_radius_m``."""

    arm_count: int
    """How many arms (at least 2)."""
    initial_joints_rad: np.ndarray
    """Each arm's initial joints, (arm_count, 7) rad; stored read-only."""
    payload_mass_kg: float = 2.0
    """The payload's mass (kg)."""
    grasp: Grasp = "point"
    """``point`` welds pass force only, ``rigid`` ones force and torque."""
    timestep_s: float = 0.001
    """MuJoCo's timestep (s)."""
    seed: int = 0
    """Seeds the bases' placement jitter."""
    placement_jitter_m: float = 0.02
    """Bound of each base's seeded uniform offset (m): in x and y on the ring, along the rim
    around a box."""
    actuator_kv: float = 100.0
    """The joints' velocity servo gain (N m s/rad)."""
    ring_radius_m: float | None = None
    """The bases' ring radius (m); None: just wide enough for the arms' reach."""
    payload_shape: PayloadShape = "hub"
    """``hub`` (the arms on a ring) or ``box`` (the arms around its rim)."""
    payload_size_m: tuple[float, float, float] | None = None
    """A box's full x, y, z sizes (m); None for a hub."""
    contacts: bool = False
    """Arm-arm, arm-payload (but the welded links) and arm-pedestal contacts act."""

    def __post_init__(self) -> None:
        q = np.array(self.initial_joints_rad, dtype=float)
        if q.shape != (self.arm_count, ARM_DOF) or not np.all(np.isfinite(q)):
            raise ConfigError(
                "initial_joints_rad",
                f"array of shape {q.shape}",
                f"finite values of shape ({self.arm_count}, {ARM_DOF})",
            )
        q.flags.writeable = False
        object.__setattr__(self, "initial_joints_rad", q)
        if self.ring_radius_m is not None and not (
            np.isfinite(self.ring_radius_m) and self.ring_radius_m > 0
        ):
            raise ConfigError("ring_radius_m", self.ring_radius_m, "a finite number > 0")


def contact_bits(geom_name: str, contacts: bool) -> tuple[int, int] | None:
    """(contype, conaffinity) of a scene geom by its name (``arm{i}/...``, ``payload/...``,
    ``pedestal{i}``), None for the floor (its bits are the environment's): see the contact
    bits above."""
    if geom_name.startswith("arm"):
        contype = ARM_CONTYPE
    elif geom_name.startswith("payload/"):
        contype = PAYLOAD_CONTYPE
    elif geom_name.startswith("pedestal"):
        contype = PEDESTAL_CONTYPE
    else:
        return None
    return contype, ARM_CONTYPE if contacts else 0


@dataclass(frozen=True, eq=False)
class Scene:
    """A compiled scene and the indices a controller needs. All index arrays are read-only.

    Arm ``i`` (0-based row, named ``arm{i+1}/``) owns ``qpos_adr[i]``, ``dof_adr[i]``,
    ``actuator_ids[i]`` (its velocity servos), ``load_actuator_ids[i]`` (its load torques),
    ``flange_site_ids[i]``, ``grasp_site_ids[i]`` and ``weld_ids[i]``. ``load_share_n`` is
    the vertical force each flange holds up, ``m g / N``.
    """

    config: SceneConfig
    spec: mujoco.MjSpec
    model: mujoco.MjModel
    n_arms: int
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    actuator_ids: np.ndarray
    load_actuator_ids: np.ndarray
    load_share_n: float
    flange_site_ids: np.ndarray
    grasp_site_ids: np.ndarray
    weld_ids: np.ndarray
    payload_body_id: int
    payload_qpos_adr: int
    camera_names: tuple[str, ...]
    joint_ids: np.ndarray = field(init=False, repr=False)  # (N, 7) each arm's hinge ids
    load_torque_limit_nm: np.ndarray = field(init=False, repr=False)  # (N, 7) KUKA limits
    _arm_of_weld: np.ndarray = field(init=False, repr=False)
    welds_in_arm_order: bool = field(init=False, repr=False)  # weld i is equality i

    def __post_init__(self) -> None:
        in_order = self.model.neq == self.n_arms and np.array_equal(
            self.weld_ids, np.arange(self.n_arms)
        )
        object.__setattr__(self, "welds_in_arm_order", bool(in_order))
        object.__setattr__(self, "joint_ids", self.model.dof_jntid[self.dof_adr])
        limit = self.model.jnt_actfrcrange[self.joint_ids, 1]
        object.__setattr__(self, "load_torque_limit_nm", limit)
        arm_of_weld = np.full(self.model.neq, -1, dtype=int)
        arm_of_weld[self.weld_ids] = np.arange(self.n_arms)
        object.__setattr__(self, "_arm_of_weld", arm_of_weld)
        for name in (
            "qpos_adr",
            "dof_adr",
            "actuator_ids",
            "load_actuator_ids",
            "flange_site_ids",
            "grasp_site_ids",
        ):
            getattr(self, name).flags.writeable = False
        for arr in (self.weld_ids, self.joint_ids, self.load_torque_limit_nm, self._arm_of_weld):
            arr.flags.writeable = False

    def make_data(self) -> mujoco.MjData:
        """A fresh MjData at keyframe ``home`` (initial joints, payload pose, the load
        torques of that pose, zero velocity targets), after mj_forward."""
        data = mujoco.MjData(self.model)
        mujoco.mj_resetDataKeyframe(self.model, data, self.model.key("home").id)
        mujoco.mj_forward(self.model, data)
        return data

    def flange_positions(self, data: mujoco.MjData) -> np.ndarray:
        """(N, 3) world positions of the flange sites ``arm{i}/attachment_site``."""
        return data.site_xpos[self.flange_site_ids]

    def flange_jacobians(self, data: mujoco.MjData, out: np.ndarray | None = None) -> np.ndarray:
        """(N, 3, 7) translational flange Jacobians, world frame, each arm's own joint columns.

        Equals ``mj_jacSite`` restricted to ``dof_adr[i]``: every arm joint is a hinge, whose
        column is ``axis_k x (p_flange - anchor_k)`` with ``xaxis``/``xanchor`` from
        mj_kinematics, evaluated for all arms at once.
        """
        if out is None:
            out = np.empty((self.n_arms, 3, ARM_DOF))
        hinge_jacobians_into(
            data.xaxis, data.xanchor, data.site_xpos, self.joint_ids, self.flange_site_ids, out
        )
        return out

    def load_torques_into(self, jac: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Each arm's gravity torque of its share of the payload, ``J_i^T f_share`` with
        ``f_share = (0, 0, m g / N)``, into ``out`` (N, 7) from the flange Jacobians ``jac``
        (N, 3, 7): only the arm's own Jacobian's vertical row and the shared constant. Each
        is cut to its joint's torque limit, as a drive cuts its torque command."""
        np.multiply(jac[:, 2, :], self.load_share_n, out=out)
        return np.clip(out, -self.load_torque_limit_nm, self.load_torque_limit_nm, out=out)

    @property
    def grasp_local_m(self) -> np.ndarray:
        """(N, 3) the grasp sites' positions in the payload's frame (fixed)."""
        return self.model.site_pos[self.grasp_site_ids].copy()

    def weld_violation_m(self, data: mujoco.MjData) -> np.ndarray:
        """(N,) distance between each flange site and its payload grasp site."""
        gap = data.site_xpos[self.flange_site_ids] - data.site_xpos[self.grasp_site_ids]
        return np.sqrt(np.einsum("ij,ij->i", gap, gap))

    def weld_force_n(self, data: mujoco.MjData) -> np.ndarray:
        """(N,) norm of the translational constraint force of each weld; 0 where inactive.

        A weld's constraint rows are contiguous in ``efc_*``; its first 3 rows are the
        translational ones.
        """
        if data.ne == 6 * self.n_arms and self.welds_in_arm_order:
            # every weld active: MuJoCo puts equality rows first, six per weld, in eq order
            f = data.efc_force[: 6 * self.n_arms].reshape(self.n_arms, 6)[:, :3]
            return np.sqrt(np.einsum("ij,ij->i", f, f))
        nefc = data.nefc
        rows = np.flatnonzero(data.efc_type[:nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
        force = np.zeros(self.n_arms)
        if rows.size == 0:
            return force
        eq_ids = data.efc_id[rows]
        is_first = np.ones(rows.size, dtype=bool)
        is_first[1:] = eq_ids[1:] != eq_ids[:-1]
        first = rows[is_first]
        arms = self._arm_of_weld[eq_ids[is_first]]
        mine = arms >= 0
        f = data.efc_force[first[mine, None] + np.arange(3)]
        force[arms[mine]] = np.sqrt(np.einsum("ij,ij->i", f, f))
        return force

    def contact_force_max_n(self, data: mujoco.MjData) -> float:
        """The largest normal force (N) of the contacts that the solver holds, 0 if none
        (``mj_contactForce``: the first entry of the contact frame's force)."""
        largest, force = 0.0, np.zeros(6)
        for k in np.flatnonzero(data.contact.efc_address >= 0):
            mujoco.mj_contactForce(self.model, data, int(k), force)
            largest = max(largest, float(force[0]))
        return largest

    def set_arm_joints(self, data: mujoco.MjData, q: np.ndarray) -> None:
        """Kinematic mode: write (N, 7) joint angles, then mj_kinematics and mj_comPos."""
        data.qpos[self.qpos_adr] = q
        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_comPos(self.model, data)

    def write_xml(self, path: str | Path) -> Path:
        """Write the scene as MJCF; it reloads with MjModel.from_xml_path (no external files).

        ``spec.to_xml()`` prints 6 significant digits, which would open the welds by about
        1e-6 m. The numbers the welds' alignment rests on (arm base frames, payload pose and
        geom masses, grasp sites, the home keyframe) are rewritten at full precision, so the
        reloaded welds start satisfied too. Other numbers keep 6 digits (joint ranges to 3e-7).
        """
        path = Path(path)
        path.write_text(_full_precision_xml(self.spec))
        return path


@borrowing(cache=True)
def hinge_jacobians_into(xaxis, xanchor, site_xpos, joint_ids, site_ids, out):
    """out[i, :, k] = axis x (p_flange - anchor) of arm i's hinge k (world frame)."""
    for i in range(joint_ids.shape[0]):
        p = site_xpos[site_ids[i]]
        for k in range(joint_ids.shape[1]):
            a, c = xaxis[joint_ids[i, k]], xanchor[joint_ids[i, k]]
            l0, l1, l2 = p[0] - c[0], p[1] - c[1], p[2] - c[2]
            out[i, 0, k] = a[1] * l2 - a[2] * l1
            out[i, 1, k] = a[2] * l0 - a[0] * l2
            out[i, 2, k] = a[0] * l1 - a[1] * l0


def _full_precision_xml(spec: mujoco.MjSpec) -> str:
    root = ElementTree.fromstring(spec.to_xml())
    world = _child(root, "worldbody")
    for frame in world.findall("frame"):
        source = spec.frame(frame.get("name"))
        _set_exact(frame, pos=source.pos, quat=source.quat)
    payload = _child(world, "body[@name='payload']")
    _set_exact(payload, pos=spec.body("payload").pos)
    for geom in payload.findall("geom"):
        _set_exact(geom, mass=np.array([spec.geom(geom.get("name")).mass]))
    for site in payload.findall("site"):
        source = spec.site(site.get("name"))
        _set_exact(site, pos=source.pos, quat=source.quat)
    _set_exact(_child(root, "keyframe/key[@name='home']"), qpos=spec.key("home").qpos)
    return ElementTree.tostring(root, encoding="unicode")


def _child(element: ElementTree.Element, path: str) -> ElementTree.Element:
    found = element.find(path)
    if found is None:
        raise IiwaCoopError(f"MuJoCo's MJCF lacks {path}")
    return found


def _set_exact(element: ElementTree.Element, **values: np.ndarray) -> None:
    for name, value in values.items():
        element.set(name, " ".join(repr(float(v)) for v in value))


def build_scene(config: SceneConfig) -> Scene:
    """Compile the N-arm scene described by ``config``."""
    _check_joint_ranges(config.initial_joints_rad)
    flange_pos_base, flange_rot_base = flange_poses(config.initial_joints_rad)
    if config.payload_shape == "box":
        base_pos, base_yaw, payload_pos = _rim_placement(config, flange_pos_base)
        ring_radius_m = float(np.linalg.norm(base_pos[:, :2], axis=1).max())
    else:
        ring_radius_m = config.ring_radius_m or _default_ring_radius(
            config.arm_count, flange_pos_base
        )
        base_pos, base_yaw = _ring_placement(config, ring_radius_m, flange_pos_base)
    yaw_rot = _yaw_matrices(base_yaw)
    grasp_pos = np.einsum("nij,nj->ni", yaw_rot, flange_pos_base) + base_pos
    grasp_rot = yaw_rot @ flange_rot_base

    spec = _environment(config.timestep_s)
    spec.modelname = f"iiwa_coop_{config.arm_count}arms"
    if config.payload_shape == "box":
        assert config.payload_size_m is not None
        _add_box_payload(
            spec, payload_pos, grasp_pos, grasp_rot, config.payload_mass_kg, config.payload_size_m
        )
    else:
        payload_pos = grasp_pos.mean(axis=0)
        _add_payload(spec, payload_pos, grasp_pos, grasp_rot, config.payload_mass_kg)
    _place_environment(spec, base_pos, ring_radius_m, float(grasp_pos[:, 2].mean()))
    for i in range(config.arm_count):
        _attach_arm(spec, i + 1, base_pos[i], base_yaw[i], config.actuator_kv)
    for i in range(1, config.arm_count + 1):
        _add_load_motors(spec, i)
    torquescale = 0.0 if config.grasp == "point" else 1.0
    for i in range(1, config.arm_count + 1):
        _add_weld(spec, i, torquescale)
    _set_contacts(spec, config.arm_count, config.contacts)
    home_qpos = np.concatenate([payload_pos, [1.0, 0, 0, 0], config.initial_joints_rad.ravel()])
    spec.add_key(name="home", qpos=home_qpos, ctrl=np.zeros(2 * config.arm_count * ARM_DOF))
    model = spec.compile()
    scene = _index_scene(config, spec, model, home_qpos)
    _set_home_load_torques(scene)
    return scene


def _set_contacts(spec: mujoco.MjSpec, n_arms: int, contacts: bool) -> None:
    """Every geom's contact bits (:func:`contact_bits`), and the <exclude> pairs: the links
    of one arm that are not parent and child, and the payload with each arm's
    :data:`WELDED_LINKS` (kept whether contacts are on or off, so both models have the
    same pairs to leave out)."""
    for geom in spec.geoms:
        bits = contact_bits(geom.name, contacts)
        if bits is not None:
            geom.contype, geom.conaffinity = bits
    links = [f"link{k}" for k in range(ARM_DOF + 1)]
    for i in range(1, n_arms + 1):
        for a in range(len(links)):
            for b in range(a + 2, len(links)):
                spec.add_exclude(bodyname1=f"arm{i}/{links[a]}", bodyname2=f"arm{i}/{links[b]}")
        for link in WELDED_LINKS:
            spec.add_exclude(bodyname1="payload", bodyname2=f"arm{i}/{link}")


def _set_home_load_torques(scene: Scene) -> None:
    """The home key's load-actuator controls: the load torques of the home pose."""
    model = scene.model
    data = mujoco.MjData(model)
    data.qpos[:] = model.key_qpos[0]
    mujoco.mj_kinematics(model, data)
    torques = scene.load_torques_into(
        scene.flange_jacobians(data), np.empty((scene.n_arms, ARM_DOF))
    )
    model.key_ctrl[0, scene.load_actuator_ids.ravel()] = torques.ravel()
    scene.spec.key("home").ctrl = model.key_ctrl[0].copy()


def _check_joint_ranges(q: np.ndarray) -> None:
    outside = np.abs(q) > HARDWARE_JOINT_LIMITS_RAD
    if np.any(outside):
        arm, joint = np.argwhere(outside)[0]
        limit = HARDWARE_JOINT_LIMITS_RAD[joint]
        raise ConfigError(
            f"initial_joints_rad[{arm}][{joint}]",
            float(q[arm, joint]),
            f"within the joint range [{-limit:.4f}, {limit:.4f}] rad",
        )


def _default_ring_radius(arm_count: int, flange_pos_base: np.ndarray) -> float:
    """Bases at least BASE_SPACING_M apart, and every flange short of the ring's centre."""
    spacing_radius = BASE_SPACING_M / (2.0 * np.sin(np.pi / arm_count))
    reach_radius = np.linalg.norm(flange_pos_base[:, :2], axis=1).max() + GRASP_RING_MARGIN_M
    return float(max(spacing_radius, reach_radius))


def _ring_placement(
    config: SceneConfig, ring_radius_m: float, flange_pos_base: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Base positions (N, 3) on top of the pedestals, and yaws (N,) that point each arm's
    initial flange at the ring's centre."""
    n = config.arm_count
    angle = 2.0 * np.pi * np.arange(n) / n
    jitter = np.random.default_rng(config.seed).uniform(
        -config.placement_jitter_m, config.placement_jitter_m, size=(n, 2)
    )
    base_pos = np.column_stack(
        [ring_radius_m * np.cos(angle), ring_radius_m * np.sin(angle), np.zeros(n)]
    )
    base_pos[:, :2] += jitter
    base_pos[:, 2] = PEDESTAL_HEIGHT_M
    towards_centre = np.arctan2(-base_pos[:, 1], -base_pos[:, 0])
    reach_angle = np.arctan2(flange_pos_base[:, 1], flange_pos_base[:, 0])
    return base_pos, towards_centre - reach_angle


def rim_points(size_m: tuple[float, float, float], n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` points (n, 2) at equal arc length around a box's rim (its x-y rectangle, full
    sizes ``size_m[:2]``) from the middle of the +x side, counter-clockwise, and the rim's
    outward unit normals there (n, 2); a point on a corner gets the corner's diagonal."""
    a, b = size_m[0] / 2.0, size_m[1] / 2.0
    corners = np.array([[a, -b], [a, b], [-a, b], [-a, -b], [a, -b]])
    normals = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    edge_len = np.linalg.norm(np.diff(corners, axis=0), axis=1)
    edge_start = np.concatenate([[0.0], np.cumsum(edge_len)])
    perimeter = edge_start[-1]
    arc = (b + perimeter * np.arange(n) / n) % perimeter
    points, outward = np.empty((n, 2)), np.empty((n, 2))
    for k, s in enumerate(arc):
        edge = min(int(np.searchsorted(edge_start, s, side="right")) - 1, 3)
        along = s - edge_start[edge]
        points[k] = corners[edge] + along / edge_len[edge] * (corners[edge + 1] - corners[edge])
        normal = normals[edge].copy()
        if np.isclose(along, 0.0, atol=1e-12):
            normal = normal + normals[edge - 1]
        outward[k] = normal / np.linalg.norm(normal)
    return points, outward


def _rim_placement(
    config: SceneConfig, flange_pos_base: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A box payload at the origin, its mid-plane at the flanges' mean height over a
    standard pedestal; each arm's flange on a rim point (:func:`rim_points`, moved along
    the rim by the seeded placement jitter), reaching in along the rim's inward normal.
    Returns the bases' positions (N, 3) (each on a pedestal of its own height, so that
    every flange meets the mid-plane), their yaws (N,) and the box's centre (3,)."""
    assert config.payload_size_m is not None
    n = config.arm_count
    points, outward = rim_points(config.payload_size_m, n)
    jitter = np.random.default_rng(config.seed).uniform(
        -config.placement_jitter_m, config.placement_jitter_m, size=n
    )
    tangent = np.column_stack([-outward[:, 1], outward[:, 0]])
    a, b = config.payload_size_m[0] / 2.0, config.payload_size_m[1] / 2.0
    points = np.clip(points + jitter[:, None] * tangent, [-a, -b], [a, b])
    centre_z = PEDESTAL_HEIGHT_M + float(flange_pos_base[:, 2].mean())
    reach_xy = np.linalg.norm(flange_pos_base[:, :2], axis=1)
    base_pos = np.column_stack(
        [points + reach_xy[:, None] * outward, centre_z - flange_pos_base[:, 2]]
    )
    low = int(np.argmin(base_pos[:, 2]))
    if base_pos[low, 2] < MIN_PEDESTAL_HEIGHT_M:
        raise ConfigError(
            f"initial_joints_rad[{low}]",
            f"a flange {base_pos[low, 2] - MIN_PEDESTAL_HEIGHT_M:.3f} m too high",
            "flange heights that a box's rim can meet on pedestals of at least "
            f"{MIN_PEDESTAL_HEIGHT_M} m",
        )
    inward_angle = np.arctan2(-outward[:, 1], -outward[:, 0])
    reach_angle = np.arctan2(flange_pos_base[:, 1], flange_pos_base[:, 0])
    return base_pos, inward_angle - reach_angle, np.array([0.0, 0.0, centre_z])


def _yaw_matrices(yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.zeros((len(yaw), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    return rot


def _mat_to_quat(rot: np.ndarray) -> np.ndarray:
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot).ravel())
    return quat


def _attach_arm(spec: mujoco.MjSpec, i: int, pos: np.ndarray, yaw: float, kv: float) -> None:
    arm = mujoco.MjSpec.from_file(str(ARM_XML_PATH))
    for key in list(arm.keys):
        arm.delete(key)
    for body in arm.bodies:
        if body.name != "world":
            body.gravcomp = 1.0
    for actuator in arm.actuators:
        actuator.set_to_velocity(kv=kv)
    frame = spec.worldbody.add_frame(
        name=f"mount{i}", pos=pos, quat=[np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)]
    )
    spec.attach(arm, prefix=f"arm{i}/", frame=frame)


def _add_load_motors(spec: mujoco.MjSpec, i: int) -> None:
    """Arm ``i``'s load torques: a motor on each joint, and the joint's KUKA torque limit
    (its velocity servo's forcerange) on the sum of both actuators' torques."""
    for k in range(1, ARM_DOF + 1):
        joint = spec.joint(f"arm{i}/joint{k}")
        servo = spec.actuator(f"arm{i}/actuator{k}")
        joint.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.actfrcrange = servo.forcerange
        spec.add_actuator(
            name=f"arm{i}/load{k}", target=joint.name, trntype=mujoco.mjtTrn.mjTRN_JOINT
        )


def _add_payload(
    spec: mujoco.MjSpec,
    payload_pos: np.ndarray,
    grasp_pos: np.ndarray,
    grasp_rot: np.ndarray,
    mass_kg: float,
) -> None:
    """A free hub-spokes-rim body, the spokes out to the grasp points, the rim joining them
    at :data:`PAYLOAD_RIM_AT` of their length; its mass spread by volume."""
    body = spec.worldbody.add_body(name="payload", pos=payload_pos)
    body.add_freejoint(name="payload/free")
    local = grasp_pos - payload_pos
    segments = [(np.zeros(3), p, PAYLOAD_SPOKE_RADIUS_M) for p in local]
    order = np.argsort(np.arctan2(local[:, 1], local[:, 0]))
    rim_pairs = (
        [(order[0], order[1])] if len(order) == 2 else zip(order, np.roll(order, -1), strict=True)
    )
    rim = PAYLOAD_RIM_AT * local
    segments += [(rim[a], rim[b], PAYLOAD_RIM_RADIUS_M) for a, b in rim_pairs]
    volumes = [
        np.pi * r**2 * np.linalg.norm(b - a) + 4.0 / 3.0 * np.pi * r**3 for a, b, r in segments
    ]
    hub_radius_m, hub_half_m = 0.06, 0.015
    hub_volume = np.pi * hub_radius_m**2 * 2.0 * hub_half_m
    density = mass_kg / (sum(volumes) + hub_volume)
    common = {"material": "payload"}
    body.add_geom(
        name="payload/hub",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[hub_radius_m, hub_half_m, 0],
        mass=density * hub_volume,
        **common,
    )
    for k, ((a, b, r), vol) in enumerate(zip(segments, volumes, strict=True)):
        body.add_geom(
            name=f"payload/segment{k}",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[r, 0, 0],
            fromto=np.concatenate([a, b]),
            mass=density * vol,
            **common,
        )
    _add_grasp_sites(body, local, grasp_rot)


def _add_box_payload(
    spec: mujoco.MjSpec,
    payload_pos: np.ndarray,
    grasp_pos: np.ndarray,
    grasp_rot: np.ndarray,
    mass_kg: float,
    size_m: tuple[float, float, float],
) -> None:
    """A free box (full sizes ``size_m``) of uniform density: MuJoCo takes its inertia from
    the geom and ``mass_kg``. Its grasp sites are the flanges' initial poses on its rim."""
    body = spec.worldbody.add_body(name="payload", pos=payload_pos)
    body.add_freejoint(name="payload/free")
    body.add_geom(
        name="payload/box",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=np.asarray(size_m) / 2.0,
        mass=mass_kg,
        material="payload",
    )
    _add_grasp_sites(body, grasp_pos - payload_pos, grasp_rot)


def _add_grasp_sites(body: mujoco.MjsBody, local: np.ndarray, grasp_rot: np.ndarray) -> None:
    for i, (p, rot) in enumerate(zip(local, grasp_rot, strict=True), start=1):
        body.add_site(
            name=f"payload/grasp{i}",
            pos=p,
            quat=_mat_to_quat(rot),
            size=[0.03, 0, 0],
            rgba=[0.1, 0.8, 0.2, 0.5],
            group=2,
        )


def _add_weld(spec: mujoco.MjSpec, i: int, torquescale: float) -> None:
    rigid = torquescale > 0.0
    weld = spec.add_equality(
        name=f"weld{i}",
        type=mujoco.mjtEq.mjEQ_WELD,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        name1=f"arm{i}/attachment_site",
        name2=f"payload/grasp{i}",
        solref=RIGID_WELD_SOLREF if rigid else WELD_SOLREF,
        solimp=RIGID_WELD_SOLIMP if rigid else WELD_SOLIMP,
    )
    weld.data[WELD_TORQUESCALE_INDEX] = torquescale


def _environment_xml_path() -> Path:
    """The static environment: ``assets/`` beside the package (a checkout, an editable
    install), else the copy that the wheel carries as ``iiwa_coop.assets``."""
    beside = Path(__file__).resolve().parents[2] / "assets" / "environment.xml"
    if beside.is_file():
        return beside
    return Path(str(resources.files("iiwa_coop.assets") / "environment.xml"))


ENVIRONMENT_XML_PATH = _environment_xml_path()


def _environment(timestep_s: float) -> mujoco.MjSpec:
    """The static environment (``assets/environment.xml``: floor, sky, materials, light,
    cameras), checked against the contact bits the payload relies on."""
    spec = mujoco.MjSpec.from_file(str(ENVIRONMENT_XML_PATH))
    spec.option.timestep = timestep_s
    floor = spec.geom("floor")
    if floor is None or floor.conaffinity != FLOOR_CONAFFINITY or spec.body("payload"):
        raise IiwaCoopError(
            f"{ENVIRONMENT_XML_PATH}: expected a floor with conaffinity "
            f"{FLOOR_CONAFFINITY} and no bodies"
        )
    return spec


def _place_environment(
    spec: mujoco.MjSpec, base_pos: np.ndarray, ring_radius_m: float, focus_z_m: float
) -> None:
    """A pedestal under every arm (up to its base), and the light and cameras placed for
    the ring's size."""
    for i, p in enumerate(base_pos, start=1):
        spec.worldbody.add_geom(
            name=f"pedestal{i}",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[PEDESTAL_RADIUS_M, p[2] / 2.0, 0],
            pos=[p[0], p[1], p[2] / 2.0],
            material="pedestal",
        )
    view_radius_m = ring_radius_m + 0.35
    spec.light("sun").pos = [0, 0, 3.0 + view_radius_m]
    focus = np.array([0.0, 0.0, 0.5 * focus_z_m])
    elevation = np.deg2rad(30.0)
    distance_m = 2.1 * view_radius_m + 0.8
    eye = focus + distance_m * np.array([0.0, -np.cos(elevation), np.sin(elevation)])
    overview = spec.camera("overview")
    overview.pos, overview.quat = eye, _look_at(eye, focus)
    top = spec.camera("top")
    height_m = 1.05 * view_radius_m / np.tan(np.deg2rad(top.fovy / 2.0))
    top.pos = focus + np.array([0.0, 0.0, height_m])


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera quaternion looking from eye to target with world z up (cameras look along -z)."""
    back = (eye - target) / np.linalg.norm(eye - target)
    right = np.cross([0.0, 0.0, 1.0], back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    return _mat_to_quat(np.column_stack([right, up, back]))


def _index_scene(
    config: SceneConfig, spec: mujoco.MjSpec, model: mujoco.MjModel, home_qpos: np.ndarray
) -> Scene:
    n = config.arm_count
    joint_ids = np.array(
        [
            [model.joint(f"arm{i}/joint{k}").id for k in range(1, ARM_DOF + 1)]
            for i in range(1, n + 1)
        ]
    )
    payload_joint = model.joint("payload/free")
    qpos_adr = model.jnt_qposadr[joint_ids]
    # The home key was written assuming the payload first, then the arms in order: check it.
    if not (
        np.array_equal(qpos_adr.ravel(), 7 + np.arange(n * ARM_DOF))
        and payload_joint.qposadr[0] == 0
        and np.array_equal(model.key("home").qpos, home_qpos)
    ):
        raise IiwaCoopError("unexpected qpos layout in the compiled scene")
    if not np.all(model.jnt_type[joint_ids] == mujoco.mjtJoint.mjJNT_HINGE):
        raise IiwaCoopError("every arm joint must be a hinge")
    return Scene(
        config=config,
        spec=spec,
        model=model,
        n_arms=n,
        qpos_adr=qpos_adr,
        dof_adr=model.jnt_dofadr[joint_ids],
        actuator_ids=_actuator_ids(model, n, "actuator"),
        load_actuator_ids=_actuator_ids(model, n, "load"),
        load_share_n=float(-model.opt.gravity[2] * model.body_mass[model.body("payload").id] / n),
        flange_site_ids=np.array(
            [model.site(f"arm{i}/attachment_site").id for i in range(1, n + 1)]
        ),
        grasp_site_ids=np.array([model.site(f"payload/grasp{i}").id for i in range(1, n + 1)]),
        weld_ids=np.array([model.equality(f"weld{i}").id for i in range(1, n + 1)]),
        payload_body_id=model.body("payload").id,
        payload_qpos_adr=int(payload_joint.qposadr[0]),
        camera_names=CAMERA_NAMES,
    )


def _actuator_ids(model: mujoco.MjModel, n: int, name: str) -> np.ndarray:
    """(n, 7) ids of the actuators ``arm{i}/{name}{k}``."""
    return np.array(
        [
            [model.actuator(f"arm{i}/{name}{k}").id for k in range(1, ARM_DOF + 1)]
            for i in range(1, n + 1)
        ]
    )
