"""Cost of collision avoidance per control period: the controller with its damper rows
against the same controller without them, in one process.

The scenario (``--scenario``: crowded8 as shipped, or circle10 with ``controller.avoidance:
{type: damper}``; kinematic, avoidance on) is run to ``--until`` seconds and its recorded
joint angles and payload poses replayed: for each period of the window ``[--from,
--until]`` (on crowded8 arms 3 and 4 close, rows active) both controllers get the same
sensing (the flange positions and Jacobians at the recorded angles, the payload's pose) and
compute their command, in turn, each timed in this process's CPU time. The avoidance's
own geometric sensing (the pairs within the influence distance and their distances,
:func:`iiwa_coop.world.clearance.tracked_pairs`, inside the rows' one compiled call) is
timed apart, on a twin of the controller's avoidance fed the same periods, and taken off,
as the sensing of the flanges is not part of the controller's cost either. Reported per
repetition and as the best of the repetitions (each controller's least mean time per
period): the mean time per period of each, the ratio without the geometric sensing (the
target: at most 1.5, docs/avoidance.md) and with it; then one more repetition with the
parts timed (which costs a little CPU time per timer).

Run: ``python benchmarks/bench_avoidance.py [--scenario crowded8] [--from 2.0] [--until
3.5] [--reps 3]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Generic, ParamSpec, TypeVar

import mujoco
import numpy as np

from iiwa_coop.config import load_scenario
from iiwa_coop.control.avoidance import Avoidance
from iiwa_coop.control.controller import CooperativeController, Sensing
from iiwa_coop.results.metrics import payload_world_pose
from iiwa_coop.run.assemble import (
    build_controller,
    build_scene_checked,
    build_schedule,
    build_trajectory,
)
from iiwa_coop.run.sim import simulate
from iiwa_coop.world.clearance import tracked_pairs

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
QUIET = ["output.video=false", "output.plots=false", "mode=kinematic"]
AVOIDANCE_ON = {"crowded8": [], "circle10": ["controller.avoidance={type: damper}"]}
TARGET_RATIO = 1.5
P = ParamSpec("P")
R = TypeVar("R")


class Timed(Generic[P, R]):
    """Wraps a callable and sums the CPU seconds spent in it."""

    def __init__(self, fn: Callable[P, R]) -> None:
        self.fn, self.total_s = fn, 0.0

    def __call__(self, *args: P.args, **kwargs: P.kwargs) -> R:
        t0 = time.process_time()
        out = self.fn(*args, **kwargs)
        self.total_s += time.process_time() - t0
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", choices=sorted(AVOIDANCE_ON), default="crowded8")
    parser.add_argument("--from", dest="start_s", type=float, default=2.0)
    parser.add_argument("--until", type=float, default=3.5)
    parser.add_argument("--reps", type=int, default=3)
    args = parser.parse_args()
    path, on_keys = SCENARIOS / f"{args.scenario}.yaml", AVOIDANCE_ON[args.scenario]
    s_on = load_scenario(path, [*QUIET, *on_keys, f"duration={args.until}"])[0]
    s_off = load_scenario(path, [*QUIET, f"duration={args.until}", "controller.avoidance=null"])[0]
    rollout = simulate(s_on)
    series = rollout.series
    scene = build_scene_checked(s_on)
    data = scene.make_data()
    t_s, q_rad = series["t"], series["q"]
    payload_pos, payload_quat = payload_world_pose(rollout, scene)
    sensing = []
    for q, pos, quat in zip(q_rad, payload_pos, payload_quat, strict=True):
        scene.set_arm_joints(data, q)
        mujoco.mj_kinematics(scene.model, data)
        sensing.append(
            Sensing(
                q.copy(),
                scene.flange_positions(data).copy(),
                scene.flange_jacobians(data).copy(),
                payload_pose=np.concatenate([pos, quat]),
            )
        )
    window = np.flatnonzero(t_s >= args.start_s - 1e-12)
    replay = Replay(sensing, t_s, window, s_on.control_dt)
    rows_mean = float(series["avoidance_rows"][window].sum(axis=1).mean())

    def controllers() -> tuple[CooperativeController, CooperativeController]:
        """Both controllers, warmed up on the run's own start up to the window."""
        on = build_controller(s_on, build_schedule(s_on), build_trajectory(s_on), scene=scene)
        off = build_controller(s_off, build_schedule(s_off), build_trajectory(s_off))
        assert isinstance(on, CooperativeController) and on.avoidance is not None
        assert isinstance(off, CooperativeController)
        for c in (on, off):
            c.reset(sensing[0])
            for k in range(window[0]):
                c.command(float(t_s[k]), sensing[k], s_on.control_dt)
        return on, off

    ratios, ratios_all = [], []
    best = {"on": np.inf, "off": np.inf, "geometry": np.inf}
    for rep in range(args.reps):
        on, off = controllers()
        assert on.avoidance is not None
        spent = _interleaved(on, off, replay)
        geometry_s = _geometry_s(on.avoidance, replay)
        on_s, off_s = spent["on"], spent["off"]
        best["off"] = min(best["off"], off_s)
        best["on"] = min(best["on"], on_s - geometry_s)
        best["geometry"] = min(best["geometry"], geometry_s)
        ratios.append((on_s - geometry_s) / off_s)
        ratios_all.append(on_s / off_s)
        print(
            f"rep {rep}: {window.size} periods, {rows_mean:.1f} rows per period over the "
            f"arms; without avoidance {off_s * 1e6:.1f} us, with {on_s * 1e6:.1f} us, of which "
            f"geometric sensing {geometry_s * 1e6:.1f} us; ratio without the sensing "
            f"{ratios[-1]:.2f}, with it {ratios_all[-1]:.2f}",
            flush=True,
        )
    print(
        f"{args.scenario}: median ratio without the geometric sensing {np.median(ratios):.2f} "
        f"(target <= {TARGET_RATIO}), with it {np.median(ratios_all):.2f}; best of "
        f"{args.reps}: without avoidance {best['off'] * 1e6:.1f} us, with it "
        f"{best['on'] * 1e6:.1f} us besides {best['geometry'] * 1e6:.1f} us of geometric "
        f"sensing: ratio {best['on'] / best['off']:.2f}"
    )
    _print_parts(*controllers(), replay)


@dataclass(frozen=True)
class Replay:
    """What both controllers are fed: the sensing of each recorded period, its time
    ``t_s`` (s), the periods timed (``window``, indices) and the control period ``dt_s``."""

    sensing: list[Sensing]
    t_s: np.ndarray
    window: np.ndarray
    dt_s: float


def _interleaved(
    on: CooperativeController, off: CooperativeController, replay: Replay
) -> dict[str, float]:
    """Each controller's mean CPU time per period (s) over the window, their periods in
    turn (the order alternating)."""
    spent = {"on": 0.0, "off": 0.0}
    for k in replay.window:
        for name, c in (("on", on), ("off", off)) if k % 2 else (("off", off), ("on", on)):
            t0 = time.process_time()
            c.command(float(replay.t_s[k]), replay.sensing[k], replay.dt_s)
            spent[name] += time.process_time() - t0
    return {name: total / replay.window.size for name, total in spent.items()}


def _geometry_s(avoidance: Avoidance, replay: Replay) -> float:
    """The mean CPU time per period (s) of the geometric sensing inside ``avoidance``'s rows
    over the window: :func:`~iiwa_coop.world.clearance.tracked_pairs` on a twin (the same
    scene and damper), fed every period from the first, as the controller's rows are."""
    twin = Avoidance(avoidance.scene, avoidance.damper, avoidance.speed_limits_rad_s)
    rows = twin.compiled
    assert rows is not None
    spent = 0.0
    for k, sensing in enumerate(replay.sensing[: replay.window[-1] + 1]):
        assert sensing.payload_pose is not None
        twin.qpos[twin.qpos_adr.ravel()] = sensing.q.ravel()
        twin.qpos[twin.payload_qpos] = sensing.payload_pose
        rows.data_qpos[:] = twin.qpos
        t0 = time.process_time()
        tracked_pairs(rows.functions, rows.model, rows.data, rows.fields, rows.geom_arm,
                      rows.payload_geom, rows.influence_m, rows.tracker)  # fmt: skip
        spent += (time.process_time() - t0) if k >= replay.window[0] else 0.0
    return spent / replay.window.size


def _print_parts(on: CooperativeController, off: CooperativeController, replay: Replay) -> None:
    """One more repetition, its parts timed: the rows (their geometric sensing included)
    and the solver's period of each controller."""
    assert on.avoidance is not None
    rows = Timed(on.avoidance.rows)
    on.avoidance.rows = rows  # type: ignore[method-assign]
    off._rows = Timed(off._rows)  # type: ignore[method-assign]  # the same timer's cost
    solves = {"on": Timed(on.solver.period), "off": Timed(off.solver.period)}
    on.solver.period, off.solver.period = solves["on"], solves["off"]  # type: ignore[method-assign]
    _interleaved(on, off, replay)
    n = replay.window.size
    print(
        f"parts (timed): the rows, their sensing included, {rows.total_s / n * 1e6:.1f} us; the "
        f"solver's period {solves['on'].total_s / n * 1e6:.1f} us against "
        f"{solves['off'].total_s / n * 1e6:.1f} us"
    )


if __name__ == "__main__":
    main()
