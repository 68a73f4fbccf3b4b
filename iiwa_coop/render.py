"""Offscreen frames and the run's MP4: the recorded states replayed through MuJoCo's renderer.

Nothing is simulated again. Frame k shows the recorded row nearest ``t = k / fps``: the arms
at their recorded joints; the payload at its recorded pose (physics mode) or moved rigidly by
the arms' mean flange displacement (kinematic mode, where the payload is not simulated). Drawn
on top: the desired path of the payload (``payload(0) + r_d(t)``, white), the payload's trace
so far (yellow), the desired point now (white sphere), and the leaders of the topology in
force, tinted magenta, so a topology switch shows as a change of tinted arms. The payload is
drawn see-through so that the paths inside its hub show.
"""

from __future__ import annotations

import copy
import importlib
import itertools
import os
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from iiwa_coop.errors import ConfigError
from iiwa_coop.rollout import Rollout
from iiwa_coop.scene import Scene

DESIRED_RGBA = np.array([1.0, 1.0, 1.0, 0.9], np.float32)
TRACE_RGBA = np.array([1.0, 0.85, 0.1, 1.0], np.float32)
LEADER_RGBA = np.array([0.9, 0.1, 0.9, 1.0], np.float32)
LEADER_TINT = 0.7  # share of LEADER_RGBA in a leader arm's geom colour
PAYLOAD_ALPHA = 0.45
PAYLOAD_OWNER = -2
DESIRED_WIDTH_PX = 2.0
TRACE_WIDTH_PX = 5.0  # wider than the desired path, which is drawn over it
DESIRED_POINT_RADIUS_M = 0.012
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
    leaders: np.ndarray  # (F, N) bool, leaders of the topology in force
    topology: np.ndarray  # (F,) index of the topology in force
    desired_path: np.ndarray  # (P, 3) the whole desired path, decimated, m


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

    Physics mode: as recorded. Kinematic mode: the home pose moved by the mean flange
    displacement (the grasp points move rigidly only if the arms keep formation)."""
    series = rollout.series
    if "payload_pos" in series:
        return series["payload_pos"], series["payload_quat"]
    home = scene.model.key("home").qpos[scene.payload_qpos_adr : scene.payload_qpos_adr + 7]
    ee = series["ee_pos"]
    pos = home[:3] + (ee - ee[:1]).mean(axis=1)
    return pos, np.broadcast_to(home[3:], (len(pos), 4))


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
        leaders=leaders[rows],
        topology=topology[rows],
        desired_path=path,
    )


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


def frame_label(replay: Replay, k: int) -> tuple[str, str]:
    """The corner text of frame k: time, topology in force and its leaders (1-based)."""
    leaders = ", ".join(str(i + 1) for i in np.flatnonzero(replay.leaders[k]))
    return (
        "time\ntopology\nleaders (magenta)",
        f"{replay.t_s[k]:.2f} s\n{replay.topology[k] + 1}\n{leaders}",
    )


def _render_model(scene: Scene, width: int, height: int) -> mujoco.MjModel:
    """A copy of the scene's model set up for cheap offscreen frames of this size."""
    model = copy.copy(scene.model)
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    model.vis.quality.offsamples = 0
    model.vis.quality.numslices, model.vis.quality.numstacks = RENDER_SLICES_STACKS
    return model


def _camera_id(model: mujoco.MjModel, name: str) -> int:
    camera = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if camera < 0:
        valid = [model.camera(i).name for i in range(model.ncam)]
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
            self._context.make_current()
            self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        self.scene = mujoco.MjvScene(model, maxgeom=MAX_SCENE_GEOMS)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._pixels = np.empty((height, width, 3), np.uint8)

    def update_scene(self, data: mujoco.MjData, camera_id: int) -> None:
        self._camera.fixedcamid = camera_id
        mujoco.mjv_updateScene(
            self.model,
            data,
            self._option,
            None,
            self._camera,
            mujoco.mjtCatBit.mjCAT_ALL,
            self.scene,
        )

    def render(self, label: tuple[str, str] | None = None) -> np.ndarray:
        """The scene as a new (height, width, 3) uint8 image, top row first; ``label``
        (left and right column) is written in the top-left corner."""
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
        if self._mjr is not None:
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


def frames(
    rollout: Rollout, scene: Scene, width: int, height: int, fps: float, camera: str
) -> Iterator[np.ndarray]:
    """The video's frames, (height, width, 3) uint8 each. Opens the GL context lazily:
    the first ``next`` raises what MuJoCo raises when none can be made."""
    model = _render_model(scene, width, height)
    camera_id = _camera_id(model, camera)
    replay = build_replay(rollout, scene, fps)
    owners = geom_owners(scene)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    with OffscreenRenderer(model, width, height) as renderer:
        for k in range(len(replay.rows)):
            set_replay_state(
                scene, model, data, replay.q[k], replay.payload_pos[k], replay.payload_quat[k]
            )
            renderer.update_scene(data, camera_id)
            decorate(renderer.scene, replay, k, owners)
            yield renderer.render(frame_label(replay, k))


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
    stream = frames(rollout, scene, out.width, out.height, out.fps, out.camera)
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
