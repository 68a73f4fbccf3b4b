"""Video speed: frames per second at 640x480 for circle10 (target >= 15 fps on 2 CPU cores
with EGL on Mesa llvmpipe).

Reports the frame loop alone (replay, overlays, mjr_render, readback) and the whole
``render_video`` call (GL context, frames, H.264 encoding by ffmpeg in its own process).

    python benchmarks/bench_render.py [--duration 5] [--mode physics] [--camera auto]
        [--layout scene+path]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from iiwa_coop.config import load_scenario
from iiwa_coop.results.render import frames, render_video
from iiwa_coop.run.assemble import scene_config
from iiwa_coop.run.sim import simulate
from iiwa_coop.world.scene import build_scene

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "circle10.yaml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0, help="simulated seconds")
    parser.add_argument("--mode", default="physics", choices=["physics", "kinematic"])
    parser.add_argument("--camera", default="auto")
    parser.add_argument("--layout", default="scene+path", choices=["scene", "scene+path"])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        overrides = [
            f"duration={args.duration}",
            f"mode={args.mode}",
            f"output.camera={args.camera}",
            f"output.video_layout={args.layout}",
            "output.width=640",
            "output.height=480",
            f"output.dir={tmp}",
        ]
        s, _ = load_scenario(SCENARIO, overrides)
        scene = build_scene(scene_config(s))
        rollout = simulate(s, scene=scene)
        o = s.output
        print(
            f"circle10, {args.mode}, {args.duration:g} s at {o.fps} fps, {o.width}x{o.height}, "
            f"camera {o.camera}, layout {o.video_layout}, MUJOCO_GL={os.environ.get('MUJOCO_GL')}"
        )

        stream = frames(rollout, scene, o.width, o.height, o.fps, o.camera, o.video_layout)
        started = time.perf_counter()
        next(stream)
        first_s = time.perf_counter() - started
        started = time.perf_counter()
        n_frames = 1 + sum(1 for _ in stream)
        loop_s = time.perf_counter() - started
        print(
            f"frame loop: {(n_frames - 1) / loop_s:.1f} fps ({1e3 * loop_s / (n_frames - 1):.1f} "
            f"ms/frame; first frame incl. GL context {1e3 * first_s:.0f} ms)"
        )

        started = time.perf_counter()
        path, reason = render_video(rollout, scene, Path(tmp) / "video.mp4")
        total_s = time.perf_counter() - started
        if path is None:
            print(reason)
            return
        size_kb = path.stat().st_size / 1024
        print(
            f"render_video: {n_frames / total_s:.1f} fps end to end ({n_frames} frames in "
            f"{total_s:.2f} s, {size_kb:.0f} KiB)"
        )


if __name__ == "__main__":
    main()
