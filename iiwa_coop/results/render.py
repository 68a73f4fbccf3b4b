"""Offscreen frames and the run's MP4: the recorded states replayed through MuJoCo's renderer.

Nothing is simulated again. Frame k shows the recorded row nearest ``t = k / fps``: the arms
at their recorded joints; the payload at its recorded pose (physics mode) or moved rigidly by
the arms' mean flange displacement (kinematic mode, where the payload is not simulated).

The scene (left) is seen by a camera framed on the team: it looks down at the arms' bases
and the whole desired path from above and to the side, at a distance that just fits them
(``output.camera: auto``, :func:`frame_points`), unless a named camera is asked for. Drawn
on top: the desired path of the payload (``payload(0) + r_d(t)``, white), the payload's
trace so far (yellow), the desired point now (white sphere), each arm's number at its base,
and the leaders of the topology in force, tinted magenta, so a topology switch shows as a
change of tinted arms; the payload's frame (x, y, z as red, green, blue arrows) at its pose
now, and the desired frame (the same colours, thin, pale) at the desired point, turned by
``R_d(t) R(0)``. The payload is drawn see-through so that the paths inside its hub show.

With ``output.video_layout: scene+path`` (the default) a second panel (right) shows the
payload's path in the plane it moves in, zoomed to the path: the desired path, the trace,
both points now, a scale bar, the current payload tracking error in mm, and the time, topology and
leaders. With ``scene`` that text sits in the scene's top-left corner instead.
"""

from __future__ import annotations

import copy
import importlib
import itertools
import os
import warnings
from collections.abc import Generator
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import mujoco
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from iiwa_coop.comms.faults import fault_windows
from iiwa_coop.errors import ConfigError
from iiwa_coop.results.metrics import rotation_matrices
from iiwa_coop.results.rollout import Rollout
from iiwa_coop.world.scene import Scene, rotations_to_quats_into

DESIRED_RGBA = np.array([1.0, 1.0, 1.0, 0.9], np.float32)
TRACE_RGBA = np.array([1.0, 0.85, 0.1, 1.0], np.float32)
LEADER_RGBA = np.array([0.9, 0.1, 0.9, 1.0], np.float32)
LEADER_TINT = 0.7  # share of LEADER_RGBA in a leader arm's geom colour
PAYLOAD_ALPHA = 0.45
PAYLOAD_OWNER = -2
DESIRED_WIDTH_PX = 3.0
TRACE_WIDTH_PX = 7.0  # wider than the desired path, which is drawn over it
DESIRED_POINT_RADIUS_M = 0.012
FRAME_AXIS_M = 0.25  # length of the drawn frame axes
FRAME_AXIS_WIDTH_M = (0.012, 0.006)  # the payload's frame, the desired one
AXIS_RGB = np.array([[0.9, 0.15, 0.1], [0.1, 0.75, 0.2], [0.15, 0.35, 0.95]], np.float32)
DESIRED_AXIS_TINT = 0.55  # share of white in the desired frame's colours
MAX_PATH_SEGMENTS = 400  # per drawn polyline
NO_GL_HELP = (
    "install EGL (apt-get install libegl1 libgl1-mesa-dri) and set MUJOCO_GL=egl, "
    "or install OSMesa (apt-get install libosmesa6) and set MUJOCO_GL=osmesa"
)
GL_PROBLEM_ENV = "IIWA_COOP_GL_PROBLEM"
GL_BACKENDS = {"egl": "egl", "osmesa": "osmesa"} | dict.fromkeys(
    ("glfw", "glx", "enable", "enabled", "on", "true", "1", ""), "glfw"
)  # MUJOCO_GL value -> mujoco.<module> with its GLContext
MAX_SCENE_GEOMS = 10_000
# Tessellation of capsules and cylinders (MuJoCo's default 28/16): on llvmpipe the frame
# cost is mostly vertex work, and 16/8 takes it from about 40 to 28 ms at 640x480.
RENDER_SLICES_STACKS = (16, 8)
# x264 at a fast preset: on 2 cores the encoder shares the CPU with the frame loop.
FFMPEG_ARGS = ("-preset", "veryfast", "-movflags", "+faststart")
_EYE = np.eye(3).ravel()
AUTO_CAMERA = "auto"
AUTO_AZIMUTH_DEG = 60.0  #: seen from the front right of the ring (x right, y away)
AUTO_ELEVATION_DEG = -50.0  #: high enough to see the back arms over the front ones
FRAME_MARGIN = 0.95  # share of the half-frame the framed points may fill
FRAME_BALL_M = 0.1  # each framed point stands for a ball this big (the links' thickness)
FREE_FOVY_DEG = 45.0
PATH_PANEL_SHARE = 0.4  # of the frame's width, for the path panel
PANEL_BG = (22, 26, 34)
PANEL_FG = (230, 230, 230)
PANEL_GRID = (70, 76, 88)
FONT_FILE = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
MAX_ARM_NUMBERS = 20  # more arms: arm 1 and every 10th are numbered
MAX_FAULT_LINES = 3
FAULT_RGB = (255, 120, 100)
_GL_ERRORS = (RuntimeError, ImportError, OSError, AttributeError, mujoco.FatalError)


@dataclass(frozen=True)
class Replay:
    """Per-frame arrays of a rollout, world frame: what each video frame shows."""

    rows: np.ndarray  # (F,) recorded row shown in each frame
    t_s: np.ndarray  # (F,) its time, s
    q: np.ndarray  # (F, N, 7) joint angles, rad
    payload_pos: np.ndarray  # (F, 3) payload body position, m
    payload_quat: np.ndarray  # (F, 4) payload orientation (w, x, y, z)
    desired_pos: np.ndarray  # (F, 3) payload(0) + r_d(t), m
    desired_rot: np.ndarray  # (F, 3, 3) the desired orientation R_d(t) R(0)
    leaders: np.ndarray  # (F, N) bool, leaders of the topology in force
    topology: np.ndarray  # (F,) index of the topology in force
    desired_path: np.ndarray  # (P, 3) the whole desired path, decimated, m
    base_pos: np.ndarray  # (N, 3) the arms' bases on the floor, m
    faults: list[list[str]]  # (F,) the labels of the faults in force in each frame


def video_duration_s(rollout: Rollout) -> float:
    """The recorded span: the scenario's duration, or less for a run that stopped early."""
    s, t = rollout.scenario, rollout.series["t"]
    row_dt_s = s.control_dt * s.output.record_every
    return float(min(s.duration, t[-1] - t[0] + row_dt_s))


def frame_rows(t_s: np.ndarray, fps: float, n_frames: int) -> np.ndarray:
    """Index of the recorded time nearest ``t_s[0] + k / fps`` for each frame k."""
    target = t_s[0] + np.arange(n_frames) / fps
    right = np.clip(np.searchsorted(t_s, target), 1, len(t_s) - 1)
    left = right - 1
    nearer_left = np.abs(t_s[left] - target) <= np.abs(t_s[right] - target)
    rows = np.where(nearer_left, left, right)
    return rows if len(t_s) > 1 else np.zeros(n_frames, int)


def payload_world_pose(rollout: Rollout, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """(T, 3) position and (T, 4) quaternion of the payload per recorded row.

    Physics mode: as recorded. Kinematic mode: the home pose moved by the rigid motion that
    puts the grasp points (the flanges at t = 0) best where the flanges are (Kabsch: the
    rotation from the SVD of the points' cross-covariance; without rotation, the mean flange
    displacement). The grasp points move rigidly only if the arms keep formation; two arms
    leave the turn about their line undetermined."""
    series = rollout.series
    if "payload_pos" in series:
        return series["payload_pos"], series["payload_quat"]
    home = scene.model.key("home").qpos[scene.payload_qpos_adr : scene.payload_qpos_adr + 7]
    ee = series["ee_pos"]
    start, now = ee[0] - ee[0].mean(axis=0), ee - ee.mean(axis=1, keepdims=True)
    u, _, vt = np.linalg.svd(np.einsum("ni,tnj->tij", start, now))
    flip = np.ones((len(ee), 3))
    flip[:, 2] = np.sign(np.linalg.det(u @ vt))
    turn = np.einsum("tji,tj,tkj->tik", vt, flip, u)  # V diag(1, 1, det) U^T
    pos = ee.mean(axis=1) + np.einsum("tij,j->ti", turn, home[:3] - ee[0].mean(axis=0))
    quat = np.empty((len(pos), 4))
    rows = (turn @ rotation_matrices(home[3:])).reshape(len(pos), 9)
    rotations_to_quats_into(rows, np.arange(len(pos)), quat)
    return pos, quat


def topology_per_row(rollout: Rollout) -> tuple[np.ndarray, np.ndarray]:
    """(T,) index of the topology in force and (T, N) its leaders: as recorded, or from the
    schedule when the controller recorded none (hold)."""
    series = rollout.series
    if "leaders" in series and "topology_index" in series:
        return series["topology_index"].astype(int), series["leaders"].astype(bool)
    schedule = rollout.schedule
    if schedule is None:
        raise ValueError("the rollout records no topology and carries no schedule")
    index = np.array([schedule.index_at(float(t)) for t in series["t"]], int)
    return index, np.array([schedule.topologies[k].leaders for k in index], bool)


def build_replay(rollout: Rollout, scene: Scene, fps: float) -> Replay:
    series = rollout.series
    n_frames = max(1, round(video_duration_s(rollout) * fps))
    rows = frame_rows(series["t"], fps, n_frames)
    pos, quat = payload_world_pose(rollout, scene)
    desired = pos[0] + series["r_d"]
    desired_rot = desired_rotations(rollout, quat[0], rows)
    stride = max(1, -(-len(desired) // MAX_PATH_SEGMENTS))
    path = np.concatenate([desired[::stride], desired[-1:]])
    topology, leaders = topology_per_row(rollout)
    return Replay(
        rows=rows,
        t_s=series["t"][rows],
        q=series["q"][rows],
        payload_pos=pos[rows],
        payload_quat=quat[rows],
        desired_pos=desired[rows],
        desired_rot=desired_rot,
        leaders=leaders[rows],
        topology=topology[rows],
        desired_path=path,
        base_pos=base_positions(scene),
        faults=faults_per_frame(rollout, rows),
    )


def desired_rotations(rollout: Rollout, start_quat: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """(F, 3, 3) the payload's desired orientation ``R_d(t) R(0)`` at the frames' rows."""
    s = rollout.scenario
    r_d = s.trajectory.build().rotation(rollout.series["t"][rows])
    return r_d @ rotation_matrices(start_quat)


def faults_per_frame(rollout: Rollout, rows: np.ndarray) -> list[list[str]]:
    """For each frame, the labels (``faults[k] type detail``) of the faults in force."""
    labels = [w.label for w in fault_windows(rollout.scenario)]
    active = rollout.series.get("fault_active")
    if active is None or not labels:
        return [[] for _ in rows]
    return [[labels[j] for j in np.flatnonzero(active[row])] for row in rows]


def base_positions(scene: Scene) -> np.ndarray:
    """(N, 3) where each arm stands: the centre of its pedestal's foot, world frame, m."""
    model = scene.model
    pos = np.array([model.geom(f"pedestal{i + 1}").pos for i in range(scene.n_arms)], float)
    pos[:, 2] = 0.0
    return pos


def set_replay_state(
    scene: Scene,
    model: mujoco.MjModel,
    data: mujoco.MjData,
    q: np.ndarray,
    payload_pos: np.ndarray,
    payload_quat: np.ndarray,
) -> None:
    """Write (N, 7) arm joints and the payload's free joint, then the poses a frame needs."""
    adr = scene.payload_qpos_adr
    data.qpos[scene.qpos_adr] = q
    data.qpos[adr : adr + 3] = payload_pos
    data.qpos[adr + 3 : adr + 7] = payload_quat
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mujoco.mj_camlight(model, data)


def geom_owners(scene: Scene) -> np.ndarray:
    """(ngeom,) who owns each geom: the 0-based arm (by its body's ``arm{i}/`` prefix),
    PAYLOAD_OWNER for the payload's geoms, or -1."""
    model = scene.model
    prefixes = [f"arm{i + 1}/" for i in range(scene.n_arms)]
    owner = np.full(model.ngeom, -1, int)
    for g in range(model.ngeom):
        name = model.body(model.geom_bodyid[g]).name
        owner[g] = next((i for i, p in enumerate(prefixes) if name.startswith(p)), -1)
    owner[model.geom_bodyid == scene.payload_body_id] = PAYLOAD_OWNER
    return owner


def add_polyline(
    scn: mujoco.MjvScene, points: np.ndarray, rgba: np.ndarray, width_px: float
) -> None:
    """Append the (P, 3) polyline as P - 1 line geoms, as many as the scene has room for."""
    for a, b in itertools.pairwise(points):
        if scn.ngeom >= scn.maxgeom:
            return
        geom = scn.geoms[scn.ngeom]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), a, _EYE, rgba)
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_LINE, width_px, a, b)
        scn.ngeom += 1


def _sphere(scn: mujoco.MjvScene, pos: np.ndarray, radius_m: float, rgba: np.ndarray) -> None:
    if scn.ngeom >= scn.maxgeom:
        return
    size = np.array([radius_m, 0.0, 0.0])
    mujoco.mjv_initGeom(scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE, size, pos, _EYE, rgba)
    scn.ngeom += 1


def _recolour(scn: mujoco.MjvScene, owners: np.ndarray, leaders: np.ndarray) -> None:
    """Tint the leaders' geoms; make the payload see-through so the paths inside it show."""
    for k in range(scn.ngeom):
        geom = scn.geoms[k]
        if geom.objtype != mujoco.mjtObj.mjOBJ_GEOM or not 0 <= geom.objid < len(owners):
            continue
        owner = owners[geom.objid]
        if owner == PAYLOAD_OWNER:
            geom.rgba[3] = PAYLOAD_ALPHA
        elif owner >= 0 and leaders[owner]:
            geom.rgba = (1 - LEADER_TINT) * geom.rgba + LEADER_TINT * LEADER_RGBA


def decorate(scn: mujoco.MjvScene, replay: Replay, k: int, owners: np.ndarray) -> None:
    """Add frame k's overlays to a scene made by ``mjv_updateScene``."""
    _recolour(scn, owners, replay.leaders[k])
    stride = max(1, -(-(k + 1) // MAX_PATH_SEGMENTS))
    trace = np.concatenate([replay.payload_pos[: k + 1 : stride], replay.payload_pos[k : k + 1]])
    add_polyline(scn, trace, TRACE_RGBA, TRACE_WIDTH_PX)
    add_polyline(scn, replay.desired_path, DESIRED_RGBA, DESIRED_WIDTH_PX)
    _sphere(scn, replay.desired_pos[k], DESIRED_POINT_RADIUS_M, DESIRED_RGBA)
    pale = (1.0 - DESIRED_AXIS_TINT) * AXIS_RGB + DESIRED_AXIS_TINT
    add_frame_axes(scn, replay.desired_pos[k], replay.desired_rot[k], pale, FRAME_AXIS_WIDTH_M[1])
    rot = rotation_matrices(replay.payload_quat[k])
    add_frame_axes(scn, replay.payload_pos[k], rot, AXIS_RGB, FRAME_AXIS_WIDTH_M[0])


def add_frame_axes(
    scn: mujoco.MjvScene, origin: np.ndarray, rot: np.ndarray, rgb: np.ndarray, width_m: float
) -> None:
    """Three arrows from ``origin`` along the columns of ``rot``, FRAME_AXIS_M long, in the
    colours ``rgb`` (3, 3): a frame's x, y and z axes."""
    for axis in range(3):
        if scn.ngeom >= scn.maxgeom:
            return
        geom = scn.geoms[scn.ngeom]
        rgba = np.append(rgb[axis], 1.0).astype(np.float32)
        tip = origin + FRAME_AXIS_M * rot[:, axis]
        mujoco.mjv_initGeom(geom, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), origin, _EYE, rgba)
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_ARROW, width_m, origin, tip)
        scn.ngeom += 1


def frame_label(replay: Replay, k: int) -> tuple[str, str]:
    """The corner text of frame k: time, topology in force and its leaders (1-based)."""
    leaders = ", ".join(str(i + 1) for i in np.flatnonzero(replay.leaders[k]))
    return (
        "time\ntopology\nleaders (magenta)",
        f"{replay.t_s[k]:.2f} s\n{replay.topology[k] + 1}\n{leaders}",
    )


# ----------------------------------------------------------------------------- camera


def camera_axes(azimuth_deg: float, elevation_deg: float) -> tuple[np.ndarray, ...]:
    """(forward, right, up) of a MuJoCo free camera at this azimuth and elevation."""
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return forward, right, np.cross(right, forward)


def project(
    points: np.ndarray,
    eye: np.ndarray,
    forward: np.ndarray,
    up: np.ndarray,
    fovy_deg: float,
    width: int,
    height: int,
) -> np.ndarray:
    """(P, 2) pixel (column, row) of world points seen by a pinhole camera, row 0 on top."""
    right = np.cross(forward, up)
    rel = np.asarray(points, float) - eye
    depth = rel @ forward
    focal_px = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.stack(
        [
            0.5 * width + focal_px * (rel @ right) / depth,
            0.5 * height - focal_px * (rel @ up) / depth,
        ],
        axis=1,
    )


def frame_points(
    points: np.ndarray,
    azimuth_deg: float,
    elevation_deg: float,
    fovy_deg: float,
    aspect: float,
    margin: float = FRAME_MARGIN,
    radius_m: float = 0.0,
) -> tuple[np.ndarray, float]:
    """(lookat, distance) of the free camera at this azimuth and elevation that sees every
    point (a ball of ``radius_m`` about it), the nearest such distance: a point q (from
    lookat) at depth D + q.f must have ``|q.r| + rho <= m tan(fovx/2) (D + q.f)`` and
    ``|q.u| + rho <= m tan(fovy/2) (D + q.f)``. The lookat is then moved so that the points'
    image is centred in the frame."""
    forward, right, up = camera_axes(azimuth_deg, elevation_deg)
    tan_y = margin * np.tan(np.deg2rad(fovy_deg) / 2.0)
    tan_x = tan_y * aspect
    lookat = 0.5 * (points.min(axis=0) + points.max(axis=0))
    for _ in range(3):
        rel = points - lookat
        along = rel @ forward
        distance = float(
            max(
                ((np.abs(rel @ right) + radius_m) / tan_x - along).max(),
                ((np.abs(rel @ up) + radius_m) / tan_y - along).max(),
            )
        )
        depth = distance + along
        x, y = (rel @ right) / depth / tan_x, (rel @ up) / depth / tan_y  # in [-1, 1]
        shift = 0.5 * (x.max() + x.min()), 0.5 * (y.max() + y.min())
        lookat = lookat + distance * (shift[0] * tan_x * right + shift[1] * tan_y * up)
    return lookat, distance


def auto_camera(
    model: mujoco.MjModel, data: mujoco.MjData, replay: Replay, aspect: float
) -> mujoco.MjvCamera:
    """A free camera framed on the team at the first frame and the whole desired path."""
    arm_bodies = [b for b in range(model.nbody) if model.body(b).name.startswith("arm")]
    points = np.concatenate(
        [data.xpos[arm_bodies], arm_number_positions(replay), replay.desired_path]
    )
    return framed_camera(points, FREE_FOVY_DEG, aspect)


def framed_camera(points: np.ndarray, fovy_deg: float, aspect: float) -> mujoco.MjvCamera:
    """A free camera at the ``auto`` angles (:data:`AUTO_AZIMUTH_DEG`,
    :data:`AUTO_ELEVATION_DEG`) that frames ``points`` (:func:`frame_points`)."""
    lookat, distance = frame_points(
        points, AUTO_AZIMUTH_DEG, AUTO_ELEVATION_DEG, fovy_deg, aspect, radius_m=FRAME_BALL_M
    )
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = lookat
    camera.distance = distance
    camera.azimuth, camera.elevation = AUTO_AZIMUTH_DEG, AUTO_ELEVATION_DEG
    return camera


def named_camera(model: mujoco.MjModel, name: str) -> mujoco.MjvCamera:
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
    camera.fixedcamid = _camera_id(model, name)
    return camera


# ----------------------------------------------------------------------------- 2-D overlays


def path_plane_axes(r_d: np.ndarray) -> tuple[int, int, int]:
    """The task axes ordered by how far the desired path moves along them: the two of the
    plane first (in x, y, z order), then the third."""
    order = np.argsort(-np.ptp(r_d, axis=0), kind="stable")
    a, b = sorted(order[:2])
    return int(a), int(b), int(order[2])


def _font(size_px: float) -> ImageFont.FreeTypeFont:
    return ImageFont.truetype(str(FONT_FILE), max(8, round(size_px)))


def _rgb(rgba: np.ndarray) -> tuple[int, int, int]:
    r, g, b = (round(255 * float(c)) for c in rgba[:3])
    return r, g, b


def arm_number_positions(replay: Replay) -> np.ndarray:
    """(N, 3) where each arm's number is written: on the floor, just outside its base."""
    centre = replay.base_pos.mean(axis=0)
    outward = replay.base_pos - centre
    norm = np.linalg.norm(outward, axis=1, keepdims=True)
    outward = np.divide(outward, norm, out=np.zeros_like(outward), where=norm > 0)
    return replay.base_pos + 0.24 * outward


class ArmNumbers:
    """Each arm's 1-based number drawn at its base, the leaders' in the leader colour."""

    def __init__(self, replay: Replay, height_px: int) -> None:
        n = len(replay.base_pos)
        self.shown = [i for i in range(n) if n <= MAX_ARM_NUMBERS or i == 0 or (i + 1) % 10 == 0]
        self.world = arm_number_positions(replay)[self.shown]
        self.font = _font(height_px / 26)
        self.pixels: np.ndarray | None = None

    def place(self, glcam: mujoco.MjvGLCamera, fovy_deg: float, width: int, height: int) -> None:
        """Project the numbers once, with the camera the first frame was drawn with."""
        eye = np.array(glcam.pos, float)
        forward, up = np.array(glcam.forward, float), np.array(glcam.up, float)
        self.pixels = project(self.world, eye, forward, up, fovy_deg, width, height)

    def draw(self, image: Image.Image, leaders: np.ndarray) -> None:
        if self.pixels is None:
            return
        draw = ImageDraw.Draw(image)
        for arm, (x, y) in zip(self.shown, self.pixels, strict=True):
            colour = _rgb(LEADER_RGBA) if leaders[arm] else (255, 255, 255)
            draw.text(
                (x, y),
                str(arm + 1),
                font=self.font,
                fill=colour,
                anchor="mm",
                stroke_width=3,
                stroke_fill=(0, 0, 0),
            )


def nice_length_m(at_most_m: float) -> float:
    """The largest 1, 2 or 5 times a power of ten that is at most ``at_most_m``."""
    decade = 10.0 ** np.floor(np.log10(at_most_m))
    return float(max(m * decade for m in (1.0, 2.0, 5.0) if m * decade <= at_most_m))


class PathPanel:
    """The video's right-hand panel: the payload's path in its plane, zoomed to it.

    A static background (title, frame, desired path, scale bar, legend) is drawn once; each
    frame adds the trace so far, the desired point and the payload now, the payload tracking error
    in mm, and the time, topology and leaders."""

    def __init__(self, replay: Replay, width: int, height: int) -> None:
        self.replay, self.width, self.height = replay, width, height
        a, b, _ = path_plane_axes(replay.desired_path - replay.desired_path[0])
        self.axes = (a, b)
        unit = min(width / 256, height / 480)
        self.unit = unit
        self.fonts = {key: _font(size * unit) for key, size in (("s", 13), ("m", 15), ("l", 22))}
        pad = 10 * unit
        self.box = (
            pad,
            86 * unit,
            width - pad,
            min(height - 150 * unit, 86 * unit + width - 2 * pad),
        )
        points = np.concatenate(
            [replay.desired_path[:, self.axes], replay.payload_pos[:, self.axes]]
        )
        lo, hi = points.min(axis=0), points.max(axis=0)
        centre, half = 0.5 * (lo + hi), 0.5 * float(max((hi - lo).max(), 1e-3))
        x0, y0, x1, y1 = self.box
        self.scale_px_per_m = 0.86 * min(x1 - x0, y1 - y0) / (2 * half)
        self.centre_m, self.centre_px = centre, (0.5 * (x0 + x1), 0.5 * (y0 + y1))
        self.background = self._background()
        self.error_mm = 1e3 * np.linalg.norm(replay.payload_pos - replay.desired_pos, axis=1)

    def to_px(self, points: np.ndarray) -> list[tuple[float, float]]:
        rel = (np.asarray(points)[:, self.axes] - self.centre_m) * self.scale_px_per_m
        return [(self.centre_px[0] + u, self.centre_px[1] - v) for u, v in rel]

    def _background(self) -> Image.Image:
        image = Image.new("RGB", (self.width, self.height), PANEL_BG)
        draw = ImageDraw.Draw(image)
        names = "xyz"
        a, b = self.axes
        view = "top view" if (a, b) == (0, 1) else "side view"
        draw.text(
            (self.width / 2, 6 * self.unit),
            f"payload path, {view} ({names[a]}-{names[b]})",
            font=self.fonts["s"],
            fill=PANEL_FG,
            anchor="mt",
        )
        draw.rectangle(self.box, outline=PANEL_GRID, width=1)
        draw.line(
            self.to_px(self.replay.desired_path),
            fill=_rgb(DESIRED_RGBA),
            width=max(2, round(2 * self.unit)),
            joint="curve",
        )
        self._scale_bar(draw)
        self._legend(draw)
        return image

    def _scale_bar(self, draw: ImageDraw.ImageDraw) -> None:
        box_w_m = (self.box[2] - self.box[0]) / self.scale_px_per_m
        length_m = nice_length_m(0.4 * box_w_m)
        x0, y = self.box[0] + 8 * self.unit, self.box[3] - 10 * self.unit
        x1 = x0 + length_m * self.scale_px_per_m
        draw.line([(x0, y), (x1, y)], fill=PANEL_FG, width=max(2, round(2 * self.unit)))
        draw.text(
            (0.5 * (x0 + x1), y - 4 * self.unit),
            f"{1e3 * length_m:g} mm",
            font=self.fonts["s"],
            fill=PANEL_FG,
            anchor="mb",
        )

    def _legend(self, draw: ImageDraw.ImageDraw) -> None:
        y = self.height - 22 * self.unit
        x = 12 * self.unit
        for label, colour, width in (("desired", DESIRED_RGBA, 2), ("payload", TRACE_RGBA, 5)):
            draw.line(
                [(x, y), (x + 22 * self.unit, y)],
                fill=_rgb(colour),
                width=max(1, round(width * self.unit)),
            )
            draw.text(
                (x + 28 * self.unit, y), label, font=self.fonts["s"], fill=PANEL_FG, anchor="lm"
            )
            x += 120 * self.unit

    def draw(self, k: int) -> np.ndarray:
        """Frame k's panel, (height, width, 3) uint8."""
        image = self.background.copy()
        draw = ImageDraw.Draw(image)
        self._draw_path(draw, k)
        self._draw_text(draw, k)
        return np.asarray(image)

    def _draw_path(self, draw: ImageDraw.ImageDraw, k: int) -> None:
        replay, r = self.replay, 5 * self.unit
        stride = max(1, -(-(k + 1) // MAX_PATH_SEGMENTS))
        trace = np.concatenate(
            [replay.payload_pos[: k + 1 : stride], replay.payload_pos[k : k + 1]]
        )
        width = max(2, round(4 * self.unit))
        draw.line(self.to_px(trace), fill=_rgb(TRACE_RGBA), width=width, joint="curve")
        (dx, dy), (px, py) = self.to_px(np.stack([replay.desired_pos[k], replay.payload_pos[k]]))
        draw.ellipse((dx - r, dy - r, dx + r, dy + r), outline=_rgb(DESIRED_RGBA), width=2)
        draw.ellipse((px - r, py - r, px + r, py + r), fill=_rgb(TRACE_RGBA), outline=(0, 0, 0))

    def _draw_text(self, draw: ImageDraw.ImageDraw, k: int) -> None:
        """Time, topology and leaders above the path; the error and any fault below it."""
        replay, u, fonts = self.replay, self.unit, self.fonts
        left, right = 12 * u, self.width - 12 * u
        draw.text((left, 28 * u), f"t = {replay.t_s[k]:.2f} s", font=fonts["m"], fill=PANEL_FG)
        topology = f"topology {replay.topology[k] + 1}"
        draw.text((right, 28 * u), topology, font=fonts["m"], fill=PANEL_FG, anchor="ra")
        leaders = ", ".join(str(i + 1) for i in np.flatnonzero(replay.leaders[k]))
        leaders = self.fit(f"leaders {leaders}", fonts["m"])
        draw.text((left, 52 * u), leaders, font=fonts["m"], fill=_rgb(LEADER_RGBA))
        y = self.box[3] + 14 * u
        draw.text((left, y), "payload tracking error now", font=fonts["s"], fill=PANEL_FG)
        error = f"{self.error_mm[k]:.3f} mm"
        draw.text((left, y + 18 * u), error, font=fonts["l"], fill=_rgb(TRACE_RGBA))
        for n, label in enumerate(replay.faults[k][:MAX_FAULT_LINES]):
            line = self.fit(label, fonts["s"])
            draw.text((left, y + (50 + 17 * n) * u), line, font=fonts["s"], fill=FAULT_RGB)

    def fit(self, text: str, font: ImageFont.FreeTypeFont) -> str:
        """``text`` cut short with an ellipsis to fit the panel's width."""
        room = self.width - 24 * self.unit
        if font.getlength(text) <= room:
            return text
        while text and font.getlength(text + "…") > room:
            text = text[:-1]
        return text.rstrip(", ") + "…"


def render_model(scene: Scene, width: int, height: int) -> mujoco.MjModel:
    """A copy of the scene's model set up for cheap offscreen frames of this size."""
    model = copy.copy(scene.model)
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    model.vis.quality.offsamples = 0
    model.vis.quality.numslices, model.vis.quality.numstacks = RENDER_SLICES_STACKS
    model.vis.global_.fovy = FREE_FOVY_DEG
    return model


def check_camera(model: mujoco.MjModel, name: str) -> None:
    """``auto`` (framed on the team and the path) or a camera of ``model`` (ConfigError)."""
    if name != AUTO_CAMERA:
        _camera_id(model, name)


def _camera_id(model: mujoco.MjModel, name: str) -> int:
    camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if camera < 0:
        valid = [AUTO_CAMERA, *(model.camera(i).name for i in range(model.ncam))]
        raise ConfigError("output.camera", name, f"expected one of {', '.join(valid)}")
    return camera


def gl_context_class() -> type:
    """The GLContext class of the backend MUJOCO_GL names now: egl, osmesa, or GLFW (for
    glfw, glx, enable/on/true/1 or unset, as in MuJoCo on Linux). Read at render time, not
    at ``import mujoco``, so a script that imported mujoco before iiwa_coop still renders
    headless with EGL. Raises RuntimeError for any other value (disable, ...)."""
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    backend = GL_BACKENDS.get(requested)
    if backend is None:
        raise RuntimeError("this value disables GL or names no backend")
    return importlib.import_module(f"mujoco.{backend}").GLContext


class OffscreenRenderer:
    """MuJoCo's offscreen pipeline (mjv_updateScene, mjr_render, mjr_readPixels) on its own
    GL context, with shadows and reflections off. Raises what the GL backend raises when no
    context can be made."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        self.model, self.width, self.height = model, width, height
        self._context = None
        self._mjr = None
        with warnings.catch_warnings():  # GLFW warns before it fails without a display
            warnings.simplefilter("ignore")
            self._context = gl_context_class()(width, height)
            try:
                self._context.make_current()
                self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
            except BaseException:
                self._context.free()  # made but unusable: not left behind
                self._context = None
                raise
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        self.scene = mujoco.MjvScene(model, maxgeom=MAX_SCENE_GEOMS)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._pixels = np.empty((height, width, 3), np.uint8)

    def update_scene(self, data: mujoco.MjData, camera: mujoco.MjvCamera) -> None:
        mujoco.mjv_updateScene(
            self.model,
            data,
            self._option,
            None,
            camera,
            mujoco.mjtCatBit.mjCAT_ALL,
            self.scene,
        )

    def render(self, label: tuple[str, str] | None = None) -> np.ndarray:
        """The scene as a new (height, width, 3) uint8 image, top row first; ``label``
        (left and right column) is written in the top-left corner."""
        if self._context is None:
            raise RuntimeError("the renderer is closed")
        self._context.make_current()
        mujoco.mjr_render(self._rect, self.scene, self._mjr)
        if label is not None:
            mujoco.mjr_overlay(
                mujoco.mjtFont.mjFONT_NORMAL,
                mujoco.mjtGridPos.mjGRID_TOPLEFT,
                self._rect,
                *label,
                self._mjr,
            )
        mujoco.mjr_readPixels(self._pixels, None, self._rect, self._mjr)
        return np.flipud(self._pixels).copy()

    def close(self) -> None:
        if self._mjr is not None and self._context is not None:
            with self._context.as_current():
                self._mjr.free()
            self._mjr = None
        if self._context is not None:
            self._context.free()
            self._context = None

    def __enter__(self) -> OffscreenRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def no_gl_reason(err: BaseException) -> str:
    """The one line a user sees when no GL context can be made. ``GL_PROBLEM_ENV`` holds
    what the package found wrong with MUJOCO_GL at import, when it had to disable GL."""
    backend = os.environ.get("MUJOCO_GL", "(unset)")
    detail = (str(err).strip().splitlines() or [type(err).__name__])[0][:160]
    problem = os.environ.get(GL_PROBLEM_ENV) or f"MUJOCO_GL={backend}: {detail}"
    return f"no video: no OpenGL context ({problem}); {NO_GL_HELP}"


def scene_width(width: int, layout: str) -> int:
    """Pixels of the frame's width given to the 3-D scene; the rest is the path panel."""
    return width if layout == "scene" else width - round(PATH_PANEL_SHARE * width)


def frames(
    rollout: Rollout,
    scene: Scene,
    width: int,
    height: int,
    fps: float,
    camera: str,
    layout: str = "scene+path",
) -> Generator[np.ndarray, None, None]:
    """The video's frames, (height, width, 3) uint8 each: the scene, and for
    ``layout="scene+path"`` the path panel beside it. Opens the GL context lazily: the
    first ``next`` raises what MuJoCo raises when none can be made."""
    model = render_model(scene, width, height)
    replay = build_replay(rollout, scene, fps)
    owners = geom_owners(scene)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    width_scene = scene_width(width, layout)
    panel = PathPanel(replay, width - width_scene, height) if width_scene < width else None
    numbers = ArmNumbers(replay, height)
    set_replay_state(scene, model, data, replay.q[0], replay.payload_pos[0], replay.payload_quat[0])
    if camera == AUTO_CAMERA:
        view = auto_camera(model, data, replay, width_scene / height)
        fovy_deg = float(model.vis.global_.fovy)
    else:
        view = named_camera(model, camera)
        fovy_deg = float(model.cam_fovy[view.fixedcamid])
    with OffscreenRenderer(model, width_scene, height) as renderer:
        for k in range(len(replay.rows)):
            set_replay_state(
                scene, model, data, replay.q[k], replay.payload_pos[k], replay.payload_quat[k]
            )
            renderer.update_scene(data, view)
            if k == 0:
                numbers.place(renderer.scene.camera[0], fovy_deg, width_scene, height)
            decorate(renderer.scene, replay, k, owners)
            pixels = renderer.render(frame_label(replay, k) if panel is None else None)
            image = Image.fromarray(pixels)
            numbers.draw(image, replay.leaders[k])
            if panel is None:
                yield np.asarray(image)
            else:
                yield np.concatenate([np.asarray(image), panel.draw(k)], axis=1)


def _ffmpeg() -> tuple[bool, str]:
    import imageio_ffmpeg
    import mediapy

    try:
        mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())
    except RuntimeError as err:
        return False, f"no video: no ffmpeg ({err}); pip install imageio-ffmpeg"
    return True, ""


def render_video(
    rollout: Rollout, scene: Scene, path: str | os.PathLike
) -> tuple[Path | None, str]:
    """Write the rollout's H.264 MP4 at ``output.fps``, ``output.width x output.height``,
    ``round(duration * fps)`` frames. Returns (path, "") or (None, one line saying why
    there is no video and what to do). The file appears only when complete."""
    out = rollout.scenario.output
    if not len(rollout.series.get("t", ())):
        return None, "no video: nothing was recorded"
    ok, reason = _ffmpeg()
    if not ok:
        return None, reason
    import mediapy

    path = Path(path)
    partial = path.with_name(f".{path.stem}.partial{path.suffix}")
    stream = frames(rollout, scene, out.width, out.height, out.fps, out.camera, out.video_layout)
    try:
        first = next(stream)
    except ConfigError as err:
        return None, f"no video: {err}"
    except _GL_ERRORS as err:
        return None, no_gl_reason(err)
    try:
        size = (out.height, out.width)
        with mediapy.VideoWriter(partial, size, fps=out.fps, ffmpeg_args=FFMPEG_ARGS) as writer:
            writer.add_image(first)
            for image in stream:
                writer.add_image(image)
        os.replace(partial, path)
    except (RuntimeError, OSError, ValueError) as err:
        return None, f"no video: writing {path.name} failed ({str(err).strip()[:160]})"
    finally:
        stream.close()
        partial.unlink(missing_ok=True)
    return path, ""
