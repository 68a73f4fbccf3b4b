"""The run's MP4: the recorded states replayed through MuJoCo's offscreen renderer, then
encoded to H.264.

The frames show a :class:`~iiwa_coop.results.replay.Replay` (nothing is simulated again).
The scene (left) is seen by a camera framed on the team: it looks down at the arms' bases
and the whole desired path from above and to the side, at a distance that just fits them
(``output.camera: auto``, :func:`~iiwa_coop.results.camera.frame_points`), unless a named
camera is asked for. Drawn on top: the desired path of the payload (``payload(0) + r_d(t)``,
white), the payload's trace so far (yellow), the desired point now (white sphere), each
arm's number at its base, and the leaders of the topology in force, tinted magenta, so a
topology switch shows as a change of tinted arms; two arms, or an arm and the payload,
within the safety distance (``physics.safety_distance``), red, with a red bar between their
closest points; the payload's frame (x, y, z as red, green, blue arrows) at its pose now,
and the desired frame (the same colours, thin, pale) at the desired point, turned by
``R_d(t) R(0)``.
The payload is drawn see-through so that the paths inside its hub show.

With ``output.video_layout: scene+path`` (the default) the path panel
(:class:`~iiwa_coop.results.overlay.PathPanel`) stands to the right; the arms' numbers and
the panel are drawn with PIL (:mod:`~iiwa_coop.results.overlay`). With ``scene`` the time,
topology and leaders sit in the scene's top-left corner instead.
"""

from __future__ import annotations

import copy
import importlib
import itertools
import os
import warnings
from collections.abc import Generator
from pathlib import Path

import mujoco
import numpy as np
from PIL import Image

from iiwa_coop.errors import ConfigError
from iiwa_coop.results.camera import AUTO_CAMERA, camera_id, framed_camera, named_camera
from iiwa_coop.results.metrics import rotation_matrices
from iiwa_coop.results.overlay import ArmNumbers, PathPanel, arm_number_positions, scene_width
from iiwa_coop.results.replay import (
    DESIRED_RGBA,
    LEADER_RGBA,
    MAX_PATH_SEGMENTS,
    TRACE_RGBA,
    Replay,
    build_replay,
)
from iiwa_coop.results.rollout import Rollout
from iiwa_coop.world.clearance import ARM_PEDESTAL, Clearance, Proximity
from iiwa_coop.world.scene import Scene

LEADER_TINT = 0.7  # share of LEADER_RGBA in a leader arm's geom colour
PAYLOAD_ALPHA = 0.45
CLOSE_RGBA = np.array([1.0, 0.05, 0.05, 1.0], np.float32)  # a pair within the safety distance
CLOSE_BAR_WIDTH_M = 0.012
PAYLOAD_OWNER = -2
DESIRED_WIDTH_PX = 3.0
TRACE_WIDTH_PX = 7.0  # wider than the desired path, which is drawn over it
DESIRED_POINT_RADIUS_M = 0.012
FRAME_AXIS_M = 0.25  # length of the drawn frame axes
FRAME_AXIS_WIDTH_M = (0.012, 0.006)  # the payload's frame, the desired one
AXIS_RGB = np.array([[0.9, 0.15, 0.1], [0.1, 0.75, 0.2], [0.15, 0.35, 0.95]], np.float32)
DESIRED_AXIS_TINT = 0.55  # share of white in the desired frame's colours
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
FREE_FOVY_DEG = 45.0
_GL_ERRORS = (RuntimeError, ImportError, OSError, AttributeError, mujoco.FatalError)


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


def mark_close_pairs(scn: mujoco.MjvScene, found: Proximity, safety_m: float) -> None:
    """Mark the pairs of arms, and of arm and payload, that are within ``safety_m``: both
    geoms red, and a red bar between their closest points (with a dot at each)."""
    close = (found.dist_m < safety_m) & (found.kind != ARM_PEDESTAL)
    marked = set(found.geom[close].ravel().tolist())
    for k in range(scn.ngeom):
        geom = scn.geoms[k]
        if geom.objtype == mujoco.mjtObj.mjOBJ_GEOM and geom.objid in marked:
            geom.rgba = CLOSE_RGBA
    for a, b in found.point_m[close]:
        _sphere(scn, a, CLOSE_BAR_WIDTH_M, CLOSE_RGBA)
        _sphere(scn, b, CLOSE_BAR_WIDTH_M, CLOSE_RGBA)
        if scn.ngeom < scn.maxgeom and np.linalg.norm(b - a) > 1e-6:
            bar = scn.geoms[scn.ngeom]
            mujoco.mjv_initGeom(
                bar, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), a, _EYE, CLOSE_RGBA
            )
            mujoco.mjv_connector(bar, mujoco.mjtGeom.mjGEOM_CAPSULE, CLOSE_BAR_WIDTH_M / 2, a, b)
            scn.ngeom += 1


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


def auto_camera(
    model: mujoco.MjModel, data: mujoco.MjData, replay: Replay, aspect: float
) -> mujoco.MjvCamera:
    """A free camera framed on the team at the first frame and the whole desired path."""
    arm_bodies = [b for b in range(model.nbody) if model.body(b).name.startswith("arm")]
    points = np.concatenate(
        [data.xpos[arm_bodies], arm_number_positions(replay), replay.desired_path]
    )
    return framed_camera(points, FREE_FOVY_DEG, aspect)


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
        camera_id(model, name)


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
    clearance, safety_m = Clearance(scene), rollout.scenario.physics.safety_distance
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
            mark_close_pairs(renderer.scene, clearance.measure(data.qpos), safety_m)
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
