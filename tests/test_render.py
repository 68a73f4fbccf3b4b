"""The run's video: frame count and size read back from the MP4, frames that show motion,
replayed states equal to the recorded ones, and a clean line instead of a video without GL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from dataclasses import replace

import imageio
import mujoco
import numpy as np
import pytest

from iiwa_coop.cli import main
from iiwa_coop.config import load_scenario, parse_scenario
from iiwa_coop.errors import ConfigError
from iiwa_coop.results.camera import FRAME_MARGIN, camera_axes, frame_points, project
from iiwa_coop.results.overlay import scene_width
from iiwa_coop.results.render import (
    decorate,
    frame_label,
    frames,
    geom_owners,
    render_video,
    set_replay_state,
)
from iiwa_coop.results.replay import build_replay, frame_rows, topology_per_row, video_duration_s
from iiwa_coop.results.rollout import Rollout
from iiwa_coop.run.assemble import assemble, build_schedule, scene_config
from iiwa_coop.run.sim import simulate
from iiwa_coop.run.viewer import LiveLoop
from iiwa_coop.world.scene import build_scene
from tests.conftest import HANG_S, SCENARIOS

CHANGED_LEVELS = 40  # a pixel "changed" between frames if a channel moved this much
LABEL_ROWS = 80  # the corner label (time, topology, leaders) lies above this pixel row
SMALL_ARMS = ["arms.count=3", "topology.edges=[[1,2],[2,3]]", "topology.leaders=[1]"]


def _set(overrides: list[str]) -> list[str]:
    return [arg for item in overrides for arg in ("--set", item)]


def read_frames(path) -> np.ndarray:
    with imageio.get_reader(path, "ffmpeg") as reader:  # len(reader) is inf: no list()
        return np.array([frame for frame in reader])


def changed_pixels(frames: np.ndarray) -> np.ndarray:
    """Per consecutive pair, the number of pixels with a channel changed by CHANGED_LEVELS."""
    diff = np.abs(np.diff(frames.astype(np.int16), axis=0)).max(axis=3)
    return (diff > CHANGED_LEVELS).sum(axis=(1, 2))


@pytest.fixture(scope="module")
def physics_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    s, _ = load_scenario(SCENARIOS / "circle10.yaml", ["duration=1.0", f"output.dir={out}"])
    scene = build_scene(scene_config(s))
    rollout = simulate(s, scene=scene)
    assert rollout.status == "completed", rollout.message
    return rollout, scene, out


@pytest.fixture(scope="module")
def physics_video(physics_run):
    rollout, scene, out = physics_run
    path, reason = render_video(rollout, scene, out / "video.mp4")
    assert reason == ""
    return path, read_frames(path)


@pytest.mark.e2e
def test_video_has_the_configured_frames_and_size(physics_run, physics_video):
    rollout, _, _ = physics_run
    path, frames = physics_video
    o = rollout.scenario.output
    assert path.name == "video.mp4" and path.is_file()
    assert abs(len(frames) - round(rollout.scenario.duration * o.fps)) <= 1
    assert frames.shape[1:] == (o.height, o.width, 3)
    assert frames.reshape(len(frames), -1).std(axis=1).min() > 10.0  # not blank
    assert not list(path.parent.glob(".video.partial*"))


@pytest.mark.e2e
def test_frames_change_while_the_arms_move_and_not_when_frozen(physics_run, physics_video):
    rollout, scene, out = physics_run
    _, frames = physics_video
    assert changed_pixels(frames[:, LABEL_ROWS:]).min() >= 5
    s = rollout.scenario
    small = s.model_copy(
        update={"output": s.output.model_copy(update={"width": 320, "height": 240})}
    )
    frozen = {
        k: v if k == "t" else np.repeat(v[:1], len(v), axis=0) for k, v in rollout.series.items()
    }
    frozen_rollout = Rollout(small, frozen, schedule=rollout.schedule)
    path, _ = render_video(frozen_rollout, scene, out / "frozen.mp4")
    still = read_frames(path)
    assert still.shape[1:] == (240, 320, 3)
    assert changed_pixels(still[:, LABEL_ROWS:]).max() == 0
    assert (changed_pixels(still[:, :LABEL_ROWS]) > 0).mean() > 0.9  # the clock runs


def test_replayed_state_is_the_recorded_state(physics_run):
    """After replay, MuJoCo's own kinematics put the flanges and the payload exactly where
    the simulation recorded them."""
    rollout, scene, _ = physics_run
    replay = build_replay(rollout, scene, rollout.scenario.output.fps)
    data = mujoco.MjData(scene.model)
    series = rollout.series
    for k in (0, len(replay.rows) // 2, len(replay.rows) - 1):
        row = replay.rows[k]
        set_replay_state(
            scene, scene.model, data, replay.q[k], replay.payload_pos[k], replay.payload_quat[k]
        )
        np.testing.assert_allclose(scene.flange_positions(data), series["ee_pos"][row], atol=1e-12)
        np.testing.assert_allclose(
            data.xpos[scene.payload_body_id], series["payload_pos"][row], atol=1e-12
        )


def test_frame_rows_pick_the_nearest_recorded_time():
    t = np.arange(0.0, 2.0, 0.003)
    fps = 24
    rows = frame_rows(t, fps, 48)
    brute = np.abs(t[None, :] - (np.arange(48) / fps)[:, None]).argmin(axis=1)
    np.testing.assert_array_equal(rows, brute)


def test_video_duration_of_a_run_that_stopped_early(physics_run):
    rollout, _, _ = physics_run
    cut = {k: v[:400] for k, v in rollout.series.items()}
    stopped = replace(rollout, series=cut, status="diverged")
    assert video_duration_s(stopped) == pytest.approx(0.4)
    assert video_duration_s(rollout) == pytest.approx(1.0)


def test_leaders_follow_the_schedule_and_their_tint_switches():
    """Without recorded leaders (hold controller), the schedule's are used: rhodonea6 has
    leaders 1, 3 before 5 s and 2, 6 after; only the leaders' geoms are tinted."""
    s, _ = load_scenario(SCENARIOS / "rhodonea6.yaml", ["mode=kinematic"])
    scene = build_scene(scene_config(s))
    data = scene.make_data()
    series = {
        "t": np.array([0.0, 4.999, 5.0, 6.0]),
        "q": np.repeat(data.qpos[scene.qpos_adr][None], 4, axis=0),
        "ee_pos": np.repeat(scene.flange_positions(data)[None], 4, axis=0),
        "r_d": np.zeros((4, 3)),
    }
    rollout = Rollout(s, series, schedule=build_schedule(s))
    topology, leaders = topology_per_row(rollout)
    assert [list(np.flatnonzero(row) + 1) for row in leaders] == [[1, 3], [1, 3], [2, 6], [2, 6]]
    assert topology.tolist() == [0, 0, 1, 1]

    replay = build_replay(rollout, scene, fps=1.0)  # frames at 0..5 s: rows 0, 1, 1, 1, 1, 2
    owners = geom_owners(scene)
    scn = mujoco.MjvScene(scene.model, maxgeom=2000)
    tinted_arms, labels = [], []
    for row in (0, 2):
        k = int(np.flatnonzero(replay.rows == row)[0])
        labels.append(frame_label(replay, k)[1])
        mujoco.mjv_updateScene(
            scene.model,
            data,
            mujoco.MjvOption(),
            None,
            mujoco.MjvCamera(),
            mujoco.mjtCatBit.mjCAT_ALL,
            scn,
        )
        decorate(scn, replay, k, owners)
        tinted = set()
        for g in scn.geoms[: scn.ngeom]:
            if g.objtype == mujoco.mjtObj.mjOBJ_GEOM and owners[g.objid] >= 0:
                original = scene.model.mat_rgba[scene.model.geom_matid[g.objid]]
                if not np.allclose(g.rgba, original, atol=1e-6):
                    tinted.add(int(owners[g.objid]) + 1)
        tinted_arms.append(sorted(tinted))
    assert tinted_arms == [[1, 3], [2, 6]]
    assert labels == ["0.00 s\n1\n1, 3", "5.00 s\n2\n2, 6"]


def test_unknown_camera_gives_a_line_not_an_error(physics_run):
    rollout, scene, out = physics_run
    s = rollout.scenario
    bad = s.model_copy(update={"output": s.output.model_copy(update={"camera": "nope"})})
    path, reason = render_video(replace(rollout, scenario=bad), scene, out / "bad.mp4")
    assert path is None
    assert reason.startswith("no video: output.camera: got 'nope'")
    assert "overview" in reason and "top" in reason


NO_GL_SCRIPT = textwrap.dedent(
    """
    from iiwa_coop.config import load_scenario
    from iiwa_coop.results.render import render_video
    from iiwa_coop.world.scene import build_scene
    from iiwa_coop.run.assemble import scene_config
    from iiwa_coop.run.sim import simulate

    s, _ = load_scenario({scenario!r}, {overrides!r})
    scene = build_scene(scene_config(s))
    path, reason = render_video(simulate(s, scene=scene), scene, {video!r})
    print("PATH", path)
    print("REASON", reason)
    """
)


def run_without_gl(tmp_path, backend: str) -> subprocess.CompletedProcess:
    overrides = ["duration=0.05", "mode=kinematic", f"output.dir={tmp_path}", *SMALL_ARMS]
    script = NO_GL_SCRIPT.format(
        scenario=str(SCENARIOS / "circle10.yaml"),
        overrides=overrides,
        video=str(tmp_path / "video.mp4"),
    )
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = backend
    return subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=HANG_S
    )


def assert_no_video_line(result: subprocess.CompletedProcess, tmp_path) -> None:
    assert result.returncode == 0, result.stderr[-2000:]
    assert "Traceback" not in result.stderr and "Warning" not in result.stderr
    assert "PATH None" in result.stdout
    reason = next(line for line in result.stdout.splitlines() if line.startswith("REASON"))
    assert reason.startswith("REASON no video: no OpenGL context")
    assert "apt-get install libegl1" in reason and "MUJOCO_GL=osmesa" in reason
    assert not (tmp_path / "video.mp4").exists()


@pytest.mark.e2e
def test_no_display_glfw_gives_the_no_video_line(tmp_path):
    """GLFW cannot make a context without a display: the run completes without video."""
    assert_no_video_line(run_without_gl(tmp_path, "glfw"), tmp_path)


@pytest.mark.e2e
def test_invalid_mujoco_gl_gives_the_no_video_line(tmp_path):
    assert_no_video_line(run_without_gl(tmp_path, "invalid"), tmp_path)


@pytest.mark.parametrize(
    ("display", "expected"),
    [(None, "no display (DISPLAY and WAYLAND_DISPLAY are unset)"), (":97", "GLFW cannot open")],
)
def test_viewer_without_a_display_prints_one_line_and_exits_3(
    display, expected, monkeypatch, capsys, tmp_path
):
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if display is None:
        monkeypatch.delenv("DISPLAY", raising=False)
    else:
        monkeypatch.setenv("DISPLAY", display)  # no X server answers there
    previous = signal.getsignal(signal.SIGTERM)  # main() installs its own
    try:
        code = main(["view", str(SCENARIOS / "circle10.yaml"), *_set(SMALL_ARMS)])
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert code == 3  # the environment, not the input (2) nor a divergence (1)
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("error: cannot open the viewer: ") and expected in err


@pytest.mark.parametrize("mode", ["physics", "kinematic"])
def test_viewer_loop_reproduces_the_simulation(mode):
    """The live loop is the simulation's loop: after k control periods its joints are the
    ones `simulate` recorded at the start of period k."""
    s, _ = load_scenario(
        SCENARIOS / "circle10.yaml", ["duration=0.05", f"mode={mode}", *SMALL_ARMS]
    )
    recorded = simulate(s).series["q"]
    loop = LiveLoop(assemble(s))
    for step in range(len(recorded) - 1):
        loop.step_period(step)
    q_live = loop.data.qpos[loop.scene.qpos_adr]
    np.testing.assert_allclose(q_live, recorded[-1], rtol=0, atol=1e-12)
    assert np.abs(recorded[-1] - recorded[0]).max() > 1e-4  # the arms did move


# ------------------------------------------------------------------ what a viewer sees

PANEL_CHANGED_SHARE = 0.01  # of the path panel's pixels, between the first and last frame
TRACE_GROWTH_PX = 150


@pytest.mark.e2e
def test_path_panel_shows_the_motion(physics_run, physics_video):
    """Between the first and the last frame the trace grows along the path: the path
    panel (right of the scene) changes in more than 1 % of its pixels, below the clock."""
    rollout, _, _ = physics_run
    _, video = physics_video
    o = rollout.scenario.output
    assert o.video_layout == "scene+path"
    panel = video[:, LABEL_ROWS:, scene_width(o.width, o.video_layout) :]
    diff = np.abs(panel[-1].astype(int) - panel[0].astype(int)).max(axis=2) > CHANGED_LEVELS
    assert diff.mean() > PANEL_CHANGED_SHARE, diff.mean()
    # the yellow trace: after 1 s, a tenth of the circle, about 65 px long and 4 px wide
    assert yellow_pixels(panel[-1]) - yellow_pixels(panel[0]) > TRACE_GROWTH_PX


def yellow_pixels(image: np.ndarray) -> int:
    return int(((image[..., 0] > 200) & (image[..., 1] > 170) & (image[..., 2] < 80)).sum())


@pytest.mark.e2e
def test_scene_layout_fills_the_frame_with_the_scene(physics_run):
    rollout, scene, _ = physics_run
    first = next(frames(rollout, scene, 320, 240, 10.0, "auto", "scene"))
    assert first.shape == (240, 320, 3)
    assert scene_width(640, "scene") == 640 and scene_width(640, "scene+path") == 384


def test_framing_fits_every_point_tightly():
    """The auto camera's distance puts every point inside the frame (margin included) and
    the outermost one on its edge: checked by projecting with an independent pinhole."""
    rng = np.random.default_rng(3)
    points = rng.uniform([-1.5, -1.0, 0.0], [1.5, 1.2, 1.0], size=(200, 3))
    width, height, fovy = 384, 480, 45.0
    lookat, distance = frame_points(points, 60.0, -50.0, fovy, width / height)
    forward, _, up = camera_axes(60.0, -50.0)
    pixels = project(points, lookat - distance * forward, forward, up, fovy, width, height)
    ndc = np.abs(pixels / [width / 2, height / 2] - 1.0)  # 0 at the centre, 1 at the edge
    assert ndc.max() == pytest.approx(FRAME_MARGIN, abs=0.01)
    assert ndc.max(axis=0).min() < FRAME_MARGIN + 1e-9


def test_camera_axes_match_mujocos_free_camera(physics_run):
    _, scene, _ = physics_run
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.azimuth, camera.elevation, camera.distance = 60.0, -50.0, 3.0
    scn = mujoco.MjvScene(scene.model, maxgeom=2000)
    data = scene.make_data()
    mujoco.mj_forward(scene.model, data)
    mujoco.mjv_updateScene(
        scene.model, data, mujoco.MjvOption(), None, camera, mujoco.mjtCatBit.mjCAT_ALL, scn
    )
    forward, _, up = camera_axes(60.0, -50.0)
    np.testing.assert_allclose(scn.camera[0].forward, forward, atol=1e-6)
    np.testing.assert_allclose(scn.camera[0].up, up, atol=1e-6)


def test_video_layout_is_validated():
    raw = {"name": "x", "arms": {"count": 2}, "topology": {"edges": [[1, 2]], "leaders": [1]}}
    raw["trajectory"] = {"type": "circle", "radius": 0.1, "period": 10.0, "plane": "xy"}
    scenario, _ = parse_scenario(raw)
    assert scenario.output.video_layout == "scene+path" and scenario.output.camera == "auto"
    with pytest.raises(ConfigError, match=r"output\.video_layout"):
        parse_scenario({**raw, "output": {"video_layout": "side"}})
