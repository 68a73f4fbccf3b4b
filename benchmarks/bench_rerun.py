"""The Rerun export's cost against the MP4's: circle10 (physics, 10 s, every period
recorded), target export time <= 0.5 x the video's and file <= 50 MB.

One simulated rollout, then, interleaved ``--reps`` times in this process: ``render_video``
(GL context, frames, H.264 encoding by ffmpeg: what ``video_s`` in summary.json times) and
``write_run_recording`` (the scene posed per period by ``mj_kinematics``, every series by
``send_columns``, the file written). Prints the medians, their ratio and the file's size.

    python benchmarks/bench_rerun.py [--duration 10] [--reps 3]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from iiwa_coop.config import load_scenario
from iiwa_coop.results.metrics import summarize
from iiwa_coop.results.render import render_video
from iiwa_coop.results.rerun import RunData, write_run_recording
from iiwa_coop.run.assemble import build_scene_checked
from iiwa_coop.run.sim import simulate

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "circle10.yaml"
TARGET_RATIO = 0.5
TARGET_MB = 50.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        s, _ = load_scenario(SCENARIO, [f"duration={args.duration}", f"output.dir={tmp}"])
        scene = build_scene_checked(s)
        rollout = simulate(s, scene=scene)
        assert rollout.schedule is not None
        run = RunData("circle10", s, rollout.series, summarize(rollout))
        video_s, export_s = [], []
        for k in range(args.reps):
            started = time.perf_counter()
            path, reason = render_video(rollout, scene, Path(tmp) / f"video{k}.mp4")
            video_s.append(time.perf_counter() - started)
            if path is None:
                raise SystemExit(f"no video: {reason}")
            started = time.perf_counter()
            rrd = write_run_recording(Path(tmp) / f"run{k}.rrd", run, scene, rollout.schedule)
            export_s.append(time.perf_counter() - started)
        ratio = np.array(export_s) / np.array(video_s)
        size_mb = rrd.stat().st_size / 1e6
        periods = len(rollout.series["t"])
        print(
            f"circle10, {s.mode}, {args.duration:g} s, {periods} recorded periods, "
            f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}, {args.reps} reps"
        )
        print(f"render_video (MP4):    median {np.median(video_s):.2f} s  {_list(video_s)}")
        print(f"write_run_recording:   median {np.median(export_s):.2f} s  {_list(export_s)}")
        print(
            f"export / video: median {np.median(ratio):.3f} (min {ratio.min():.3f}, max "
            f"{ratio.max():.3f}; target <= {TARGET_RATIO:g})"
        )
        print(
            f"run.rrd: {size_mb:.1f} MB (target <= {TARGET_MB:g}); video.mp4: "
            f"{path.stat().st_size / 1e6:.1f} MB"
        )


def _list(values: list[float]) -> str:
    return "[" + ", ".join(f"{v:.2f}" for v in values) + "]"


if __name__ == "__main__":
    main()
