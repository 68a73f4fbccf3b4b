"""The benchmark suite: closed-loop cost, scaling with the arm count, per-arm QP solves.

1. Closed loop against the physics floor, circle10 (physics): wall time per simulated
   second of the loop after start-up with ``rnn`` and with ``hold`` (zero velocity), and
   of bare ``mj_step`` on the same compiled scene; the ratios per repetition, median and
   spread: (a) loop / bare, (b) rnn / hold; (c) ring100's rnn / hold and realtime factor;
   (d) the cold start (imports, scene build, first run compiling every kernel, from an
   empty numba cache, in fresh processes; not with ``--quick``); where the time goes (the
   loop's timing hook, ``simulate(part_times=...)``, and timers around the public
   ``Network.exchange`` and ``JointSolver.period``); the floor of (a) in motion (the
   ``rnn`` run's controls replayed through bare ``mj_step``: the same trajectory to the
   bit, without the loop; and that plus the solver's period, as if all else were free).
2. Scaling: N arms on a ring, 30% leaders, physics, ``rnn`` and ``hold``; the controller's
   own cost per arm (the hook's ``command`` part) and the difference to ``hold``.
3. Per-arm solve: QPs (12) recorded from circle10's closed loop, solved by the RNN (16)
   over one control period (warm-started from the closed loop's state, and from zero),
   by daqp (``solve_exact``), and by mink's ``solve_ik``; time and distance to the exact
   optimum.
4. Kinematic mode: circle10 as in the paper (no physics).

Runs side by side in one process (methods interleaved in every repetition), pinned to one
CPU; medians over the repetitions. Writes ``benchmarks/results.json`` (or ``--out``) with
the machine's description. Run by hand: ``python benchmarks/run.py [--quick] [--targets]``
(``--targets``: section 1 with (c) and (d) only).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from iiwa_coop.comms.network import Network
from iiwa_coop.config import Scenario, parse_scenario, read_yaml
from iiwa_coop.control.controller import RNNSolver, SplitPeriod
from iiwa_coop.control.qp import ArmQPs, solve_exact
from iiwa_coop.control.rnn import ProjectionRNN
from iiwa_coop.results.rollout import Rollout
from iiwa_coop.run import sim
from iiwa_coop.run.assemble import scene_config
from iiwa_coop.world.arm import ARM_XML_PATH
from iiwa_coop.world.scene import Scene, build_scene

ROOT = Path(__file__).resolve().parents[1]
CIRCLE10 = ROOT / "scenarios" / "circle10.yaml"
RING100 = ROOT / "scenarios" / "ring100.yaml"
LEADER_SHARE = 0.3
TARGET_LOOP_OVER_BARE = 1.5
TARGET_RNN_OVER_HOLD = 1.25
TARGET_RING100_RNN_OVER_HOLD = 1.3
TARGET_PER_ARM_GROWTH = 1.5
TARGET_REALTIME_N10 = 5.0


@dataclass(frozen=True)
class Settings:
    """How much to run: the full suite, or ``--quick`` (a few seconds, for the tests)."""

    reps: int
    closed_loop_s: float | None  # None: the scenario's own duration
    scaling_arms: tuple[int, ...]
    scaling_s: float
    solve_qps: int
    solve_record_s: float | None  # None: the scenario's own duration
    kinematic_s: float | None
    ring_s: float
    cold_reps: int

    @classmethod
    def make(cls, quick: bool, reps: int | None) -> Settings:
        if quick:
            return cls(reps or 1, 0.2, (2, 5), 0.2, 50, 0.05, 0.2, 0.05, 0)
        return cls(reps or 3, None, (2, 5, 10, 20, 50, 100), 2.0, 1000, None, None, 2.0, 3)


# ---------------------------------------------------------------------------------------
# Scenarios and timing
# ---------------------------------------------------------------------------------------


def circle10_raw() -> dict[str, Any]:
    return read_yaml(CIRCLE10)


def scenario(raw: dict[str, Any], **top: Any) -> Scenario:
    """circle10 (or ``raw``) with top-level keys replaced."""
    return parse_scenario({**raw, **top})[0]


def with_method(s: Scenario, method: str) -> Scenario:
    raw = s.model_dump(mode="json")
    raw["controller"]["method"] = method
    return parse_scenario(raw)[0]


def ring_raw(n_arms: int) -> dict[str, Any]:
    """circle10 with N arms on a ring; leaders spread evenly, 30% of the arms (>= 1)."""
    raw = circle10_raw()
    n_leaders = max(1, round(LEADER_SHARE * n_arms))
    leaders = sorted({int(k * n_arms / n_leaders) + 1 for k in range(n_leaders)})
    raw["arms"] = {**raw["arms"], "count": n_arms}
    raw["topology"] = {"graph": "ring", "leaders": leaders}
    return raw


def run_once(
    s: Scenario, scene: Scene, part_times: dict[str, float] | None = None, loop: str = "auto"
) -> Rollout:
    rollout = sim.simulate(s, scene=scene, part_times=part_times, loop=loop)
    if rollout.status != "completed" or rollout.mujoco_warnings:
        raise RuntimeError(f"{s.name} {s.controller.method}: {rollout.status} {rollout.message}")
    return rollout


def loop_per_sim_s(rollout: Rollout) -> float:
    """Wall seconds per simulated second of the loop after start-up (the first period,
    which compiles or loads the kernels, and everything before it, left out)."""
    periods = rollout.control_steps - 1
    return (rollout.wall_time_s - rollout.startup_s) / (periods * rollout.scenario.control_dt)


def bare_per_sim_s(scene: Scene, steps: int) -> float:
    """Wall seconds per simulated second of ``mj_step`` alone on ``scene``'s compiled model
    (zero control, from the home keyframe): the physics floor."""
    model, data = scene.model, scene.make_data()
    start = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return (time.perf_counter() - start) / (steps * model.opt.timestep)


@contextmanager
def applied_controls() -> Iterator[dict[str, Any]]:
    """Record the controls the loop hands MuJoCo: ``data.ctrl`` at every ``mujoco.mj_step2``
    (the second half of each period's step, after actuation), and the last ``MjData``."""
    applied: dict[str, Any] = {"ctrl": [], "data": None}
    step2 = mujoco.mj_step2

    def recording(model: mujoco.MjModel, data: mujoco.MjData) -> None:
        applied["ctrl"].append(data.ctrl.copy())
        applied["data"] = data
        step2(model, data)

    mujoco.mj_step2 = recording
    try:
        yield applied
    finally:
        mujoco.mj_step2 = step2


def replay_per_sim_s(
    scene: Scene, controls: list[np.ndarray], steps_per_control: int
) -> tuple[float, np.ndarray]:
    """Wall seconds per simulated second of ``mj_step`` alone on ``scene``'s compiled model,
    from the home keyframe, with the recorded ``controls`` (each held for a control period):
    the run's own trajectory without its loop. Returns it and the final ``qpos``."""
    model, data = scene.model, scene.make_data()
    start = time.perf_counter()
    for ctrl in controls:
        data.ctrl[:] = ctrl
        for _ in range(steps_per_control):
            mujoco.mj_step(model, data)
    elapsed = time.perf_counter() - start
    return elapsed / (len(controls) * steps_per_control * model.opt.timestep), data.qpos.copy()


def bench_floor(s: Scenario, reps: int) -> dict[str, Any]:
    """The physics floor of (a) in motion: one ``rnn`` run's controls replayed through bare
    ``mj_step`` (the same trajectory to the bit: checked on the final ``qpos``), against
    bare ``mj_step`` from rest (interleaved); what stays of a loop whose every other part
    cost nothing."""
    scene = build_scene(scene_config(s))
    with applied_controls() as applied:  # the reference loop's Python mj_step2, recorded
        run_once(with_method(s, "rnn"), scene, loop="reference")
    controls, final_qpos = applied["ctrl"], applied["data"].qpos.copy()
    replay, bare = [], []
    for _ in range(reps):
        bare.append(bare_per_sim_s(scene, len(controls) * s.steps_per_control))
        per_s, qpos = replay_per_sim_s(scene, controls, s.steps_per_control)
        if not np.array_equal(qpos, final_qpos):
            raise RuntimeError("the replayed controls left the run's trajectory")
        replay.append(per_s)
    return {
        "replay_wall_per_sim_s": float(np.median(replay)),
        "bare_wall_per_sim_s": float(np.median(bare)),
        "replay_over_bare": ratio_spread(replay, bare),
    }


def timed_runs(s: Scenario, methods: list[str], reps: int) -> dict[str, dict[str, Any]]:
    """Median wall time per simulated second of each method's loop after start-up
    (interleaved; the compiled loop where it covers the method), its median command time per
    control step (the loop's timing hook, :class:`iiwa_coop.run.sim.Simulation`, in a second
    run: the hook takes the reference loop), and the median of bare ``mj_step`` on the same
    scene (``bare``, interleaved with them); ``reps`` the values of each repetition."""
    scene = build_scene(scene_config(s))
    variants = {m: with_method(s, m) for m in methods}
    for m in methods:  # warm-up: compiled kernels (the compiled loop's too), caches
        run_once(variants[m].model_copy(update={"duration": 0.01}), scene, loop="compiled")
    per_s: dict[str, list[float]] = {m: [] for m in [*methods, "bare"]}
    command_s: dict[str, list[float]] = {m: [] for m in methods}
    n_steps = round(s.duration / s.timestep)
    for _ in range(reps):
        per_s["bare"].append(bare_per_sim_s(scene, n_steps))
        for m in methods:
            per_s[m].append(loop_per_sim_s(run_once(variants[m], scene, loop="compiled")))
            parts: dict[str, float] = {}
            rollout = run_once(variants[m], scene, parts)
            command_s[m].append(parts["command"] / rollout.control_steps)
    out: dict[str, dict[str, Any]] = {
        m: {"wall_per_sim_s": float(np.median(v)), "reps": v} for m, v in per_s.items()
    }
    for m, c in command_s.items():
        out[m]["command_s"] = float(np.median(c))
    return out


@contextmanager
def timers(targets: list[tuple[object, str, str]]) -> Iterator[dict[str, list[float]]]:
    """Wrap ``owner.attr`` (public methods) for each target with a timer; yields
    ``{label: [seconds, calls]}``. A target that no longer exists is an error."""
    totals: dict[str, list[float]] = {}
    saved = []
    for owner, attr, label in targets:
        if not hasattr(owner, attr):
            raise AttributeError(f"benchmark target {owner!r}.{attr} is gone: update the parts")
        original = getattr(owner, attr)
        slot = totals.setdefault(label, [0.0, 0.0])
        setattr(owner, attr, _timed(original, slot))
        saved.append((owner, attr, original))
    try:
        yield totals
    finally:
        for owner, attr, original in reversed(saved):
            setattr(owner, attr, original)


SOLVER_PERIOD = "solver period: (7), (9), (10), (12c), (16), checks"
COMMAND_PARTS = [
    (Network, "exchange", "network.exchange"),
    (RNNSolver, "period", SOLVER_PERIOD),
    (SplitPeriod, "period", "solver period: kernels around solve"),
]


def _timed(function: Callable, slot: list[float]) -> Callable:
    clock = time.perf_counter

    def wrapped(*args, **kwargs):
        start = clock()
        try:
            return function(*args, **kwargs)
        finally:
            slot[0] += clock() - start
            slot[1] += 1

    return wrapped


def ratio_spread(num: list[float], den: list[float]) -> dict[str, float]:
    """Median, min and max of the per-repetition ratios num[k] / den[k]."""
    r = np.array(num) / np.array(den)
    return {"median": float(np.median(r)), "min": float(r.min()), "max": float(r.max())}


# ---------------------------------------------------------------------------------------
# 1. Closed loop against the physics floor, and where the time goes
# ---------------------------------------------------------------------------------------


def breakdown(s: Scenario) -> dict[str, Any]:
    """Microseconds per control step in each part of the loop (its timing hook) and, in
    the command, the network's exchange and the solver's period (one instrumented run)."""
    scene = build_scene(scene_config(s))
    run_once(s.model_copy(update={"duration": 0.01}), scene)
    parts: dict[str, float] = {}
    with timers(COMMAND_PARTS) as spent:
        rollout = run_once(s, scene, parts)
    steps = rollout.control_steps
    loop = 1e6 * rollout.wall_time_s / steps
    us = {k: 1e6 * v / steps for k, v in parts.items()}
    us["loop: other (Python, progress, start-up)"] = loop - sum(us.values())
    command = {label: 1e6 * v[0] / steps for label, v in spent.items() if v[1]}
    if command:
        command["command: other"] = us["command"] - sum(command.values())
    return {"loop_us_per_step": loop, "parts_us": us, "command_parts_us": command}


def bench_closed_loop(settings: Settings) -> dict[str, Any]:
    """circle10 physics: the loop of ``rnn`` and ``hold`` against bare ``mj_step`` on the
    same compiled scene, ratios per repetition (targets (a) and (b))."""
    raw = circle10_raw()
    s = scenario(raw, mode="physics")
    if settings.closed_loop_s is not None:
        s = scenario(raw, mode="physics", duration=settings.closed_loop_s)
    runs = timed_runs(s, ["rnn", "hold"], settings.reps)
    rnn, hold, bare = (runs[m]["reps"] for m in ("rnn", "hold", "bare"))
    breakdowns = {m: breakdown(with_method(s, m)) for m in ("rnn", "hold")}
    floor = bench_floor(s, settings.reps)
    solver_s = 1e-6 * breakdowns["rnn"]["command_parts_us"][SOLVER_PERIOD] / s.control_dt
    replay_s, bare_s = floor["replay_wall_per_sim_s"], floor["bare_wall_per_sim_s"]
    floor["with_solver_period_over_bare"] = (replay_s + solver_s) / bare_s
    return {
        "scenario": s.name,
        "duration_s": s.duration,
        "reps": settings.reps,
        "rnn_wall_per_sim_s": runs["rnn"]["wall_per_sim_s"],
        "hold_wall_per_sim_s": runs["hold"]["wall_per_sim_s"],
        "bare_wall_per_sim_s": runs["bare"]["wall_per_sim_s"],
        "loop_over_bare": ratio_spread(rnn, bare),
        "hold_over_bare": ratio_spread(hold, bare),
        "ratio_rnn_over_hold": ratio_spread(rnn, hold),
        "breakdown": breakdowns,
        "floor": floor,
    }


def bench_ring100(settings: Settings) -> dict[str, Any]:
    """ring100 (scenarios/ring100.yaml) physics: ``rnn`` over ``hold`` and the realtime
    factor (target (c))."""
    s = parse_scenario({**read_yaml(RING100), "mode": "physics", "duration": settings.ring_s})[0]
    runs = timed_runs(s, ["rnn", "hold"], settings.reps)
    return {
        "duration_s": s.duration,
        "rnn_over_hold": ratio_spread(runs["rnn"]["reps"], runs["hold"]["reps"]),
        "loop_over_bare": ratio_spread(runs["rnn"]["reps"], runs["bare"]["reps"]),
        "realtime_factor_rnn": 1.0 / runs["rnn"]["wall_per_sim_s"],
        "realtime_factor_hold": 1.0 / runs["hold"]["wall_per_sim_s"],
    }


COLD_START = """
import gc, json, time
from numba.core.registry import CPUDispatcher
t0 = time.perf_counter()
from iiwa_coop.run.assemble import scene_config
from iiwa_coop.config import load_scenario
from iiwa_coop.world.scene import build_scene
from iiwa_coop.run.sim import simulate
t1 = time.perf_counter()
s = load_scenario({path!r}, ["duration=0.002", "mode=physics"])[0]
scene = build_scene(scene_config(s))
t2 = time.perf_counter()
rollout = simulate(s, scene=scene)
t3 = time.perf_counter()
assert rollout.status == "completed", rollout.message
# type(), not isinstance(): isinstance() of a weak proxy whose object is gone raises
twice = sorted(
    f.py_func.__qualname__ for f in gc.get_objects()
    if issubclass(type(f), CPUDispatcher) and len(f.signatures) > 1
)
print(json.dumps({{"import_s": t1 - t0, "scene_s": t2 - t1, "first_run_s": t3 - t2,
                  "compiled_twice": twice}}))
"""


def bench_cold_start(reps: int) -> dict[str, Any]:
    """circle10 physics from an empty numba cache, in fresh processes (target (d)): the
    imports, the scene build, and a 2-period run (compiling every kernel it calls);
    medians over ``reps`` processes."""
    rows = []
    for _ in range(reps):
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "NUMBA_CACHE_DIR": cache}
            code = COLD_START.format(path=str(CIRCLE10))
            done = subprocess.run(
                [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
            )
            rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
    times = [k for k in rows[0] if k.endswith("_s")]
    out: dict[str, Any] = {k: float(np.median([r[k] for r in rows])) for k in times}
    out["compiled_twice"] = sorted({name for r in rows for name in r["compiled_twice"]})
    out["total_s"] = out["import_s"] + out["scene_s"] + out["first_run_s"]
    return out


def bench_scaling(settings: Settings) -> list[dict[str, Any]]:
    rows = []
    for n_arms in settings.scaling_arms:
        s = scenario(ring_raw(n_arms), mode="physics", duration=settings.scaling_s)
        runs = timed_runs(s, ["rnn", "hold"], settings.reps)
        rnn, hold = runs["rnn"]["wall_per_sim_s"], runs["hold"]["wall_per_sim_s"]
        steps_per_s = 1.0 / s.control_dt
        rows.append(
            {
                "arms": n_arms,
                "leaders": s.topology.leaders,
                "rnn_wall_per_sim_s": rnn,
                "hold_wall_per_sim_s": hold,
                "realtime_factor_rnn": 1.0 / rnn,
                "command_us_per_arm": 1e6 * runs["rnn"]["command_s"] / n_arms,
                "difference_us_per_arm": 1e6 * (rnn - hold) / steps_per_s / n_arms,
            }
        )
    return rows


# ---------------------------------------------------------------------------------------
# 3. Per-arm solves on recorded QPs
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Recorded:
    """One control period of the closed loop: the QPs, the RNN state before the period,
    and the joint angles the QPs were built at."""

    qps: ArmQPs
    x_prev: np.ndarray
    lam_prev: np.ndarray
    q: np.ndarray


def record_periods(s: Scenario, scene: Scene) -> list[Recorded]:
    """Run ``s`` with the RNN and keep every period's QPs and the RNN's prior state."""
    periods: list[Recorded] = []
    period = RNNSolver.period

    def period_spy(self, inputs, dt_s):
        x_prev, lam_prev = self.rnn.x.copy(), self.rnn.lam.copy()
        out = period(self, inputs, dt_s)
        w = inputs.work
        qps = ArmQPs(inputs.jac.copy(), w.u.copy(), w.lo.copy(), w.hi.copy())
        periods.append(Recorded(qps, x_prev, lam_prev, inputs.q.copy()))
        return out

    RNNSolver.period = period_spy  # type: ignore[method-assign]
    try:  # the reference loop: the compiled one calls the period's kernel, not this
        run_once(with_method(s, "rnn"), scene, loop="reference")
    finally:
        RNNSolver.period = period  # type: ignore[method-assign]
    return periods


def _accuracy(x: np.ndarray, x_star: np.ndarray, jac, u, lo, hi) -> dict[str, float]:
    """Over QPs (K, 7): |x - x*|_inf and |J x - u| (median, max), worst bound excess."""
    dist = np.abs(x - x_star).max(axis=1)
    residual = np.linalg.norm(np.einsum("kij,kj->ki", jac, x) - u, axis=1)
    excess = np.maximum(x - hi, lo - x).max()
    return {
        "dx_median_rad_s": float(np.median(dist)),
        "dx_max_rad_s": float(dist.max()),
        "residual_median_m_s": float(np.median(residual)),
        "residual_max_m_s": float(residual.max()),
        "bound_excess_max_rad_s": float(max(excess, 0.0)),
    }


def _rnn_batched(periods, eps, step_s, dt_s, warm: bool) -> tuple[np.ndarray, np.ndarray]:
    """The RNN over one period for all arms of each recorded period at once (as the
    controller calls it); returns x (K, 7) and the time per arm of each period (K,)."""
    n_arms = periods[0].qps.jac.shape[0]
    rnn = ProjectionRNN(n_arms, eps, step_s=step_s)
    xs, times = [], []
    for p in periods:
        rnn.reset(p.x_prev if warm else None, p.lam_prev if warm else None)
        start = time.perf_counter()
        x = rnn.advance(p.qps, dt_s)
        times += [(time.perf_counter() - start) / n_arms] * n_arms
        xs.append(x.copy())
    return np.concatenate(xs), np.array(times)


def _rnn_single(periods, eps, step_s, dt_s, warm: bool) -> tuple[np.ndarray, np.ndarray]:
    """The RNN over one period, one arm per call."""
    rnn = ProjectionRNN(1, eps, step_s=step_s)
    xs, times = [], []
    for p in periods:
        for i in range(p.qps.jac.shape[0]):
            qp = ArmQPs(
                p.qps.jac[i : i + 1],
                p.qps.task_vel[i : i + 1],
                p.qps.lo[i : i + 1],
                p.qps.hi[i : i + 1],
            )
            if warm:
                rnn.reset(p.x_prev[i : i + 1], p.lam_prev[i : i + 1])
            else:
                rnn.reset()
            start = time.perf_counter()
            x = rnn.advance(qp, dt_s)
            times.append(time.perf_counter() - start)
            xs.append(x[0].copy())
    return np.array(xs), np.array(times)


def _daqp(jac, u, lo, hi) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    xs, times, ok = [], [], []
    for k in range(len(jac)):
        start = time.perf_counter()
        x, _ = solve_exact(jac[k], u[k], lo[k], hi[k])
        times.append(time.perf_counter() - start)
        ok.append(x is not None)
        xs.append(np.full(jac.shape[2], np.nan) if x is None else x)
    return np.array(xs), np.array(times), np.array(ok)


def base_rotations(scene: Scene) -> np.ndarray:
    """(N, 3, 3) world orientation of each arm's base body (parent of its first joint)."""
    model, data = scene.model, scene.make_data()
    first_joint = model.dof_jntid[scene.dof_adr[:, 0]]
    bases = model.body_parentid[model.jnt_bodyid[first_joint]]
    return data.xmat[bases].reshape(-1, 3, 3).copy()


def _mink(s: Scenario, scene: Scene, periods: list[Recorded]) -> dict[str, Any]:
    """mink's ``solve_ik`` on one arm's model, with the same bounds as (12c): a
    position-only FrameTask on ``attachment_site`` whose target is ``p + u dt`` (so the
    task asks for the flange velocity u), ConfigurationLimit with gain ``alpha dt`` on
    the controller's angle limits, VelocityLimit at the speed limit."""
    try:
        import mink
    except ImportError:
        return {"skipped": "mink is not installed (pip install -e '.[bench]')"}
    dt_s, alpha = s.control_dt, s.controller.alpha
    angle_min, angle_max = s.arms.joint_limits
    speed_min, speed_max = s.arms.velocity_limits
    if speed_min != -speed_max:
        return {"skipped": "mink's VelocityLimit is symmetric; the scenario's is not"}
    model = mujoco.MjModel.from_xml_path(str(ARM_XML_PATH))
    model.jnt_range[:] = (angle_min, angle_max)
    configuration = mink.Configuration(model)
    task = mink.FrameTask("attachment_site", "site", position_cost=1.0, orientation_cost=0.0)
    names = [model.joint(j).name for j in range(model.njnt)]
    limits = [
        mink.ConfigurationLimit(model, gain=alpha * dt_s),
        mink.VelocityLimit(model, dict.fromkeys(names, speed_max)),
    ]
    rot = base_rotations(scene)
    xs, solve_times, update_times, jac_gap = [], [], [], 0.0
    for p in periods:
        for i in range(len(p.q)):
            start = time.perf_counter()
            configuration.update(p.q[i])
            update_times.append(time.perf_counter() - start)
            local = configuration.get_frame_jacobian("attachment_site", "site")[:3]
            pose = configuration.get_transform_frame_to_world("attachment_site", "site")
            jac_local = pose.rotation().as_matrix() @ local  # world frame of the arm model
            jac_gap = max(jac_gap, np.abs(rot[i] @ jac_local - p.qps.jac[i]).max())
            step = rot[i].T @ p.qps.task_vel[i] * dt_s
            task.set_target(
                mink.SE3.from_rotation_and_translation(pose.rotation(), pose.translation() + step)
            )
            start = time.perf_counter()
            v = mink.solve_ik(configuration, [task], dt_s, "daqp", limits=limits)
            solve_times.append(time.perf_counter() - start)
            xs.append(v)
    if jac_gap > 1e-9:
        raise RuntimeError(f"mink's arm model and the scene disagree: |dJ| = {jac_gap:.1e}")
    return {
        "x": np.array(xs),
        "times": np.array(solve_times),
        "update_median_us": 1e6 * float(np.median(update_times)),
        "jacobian_gap": jac_gap,
    }


def bench_solve(settings: Settings) -> dict[str, Any]:
    raw = circle10_raw()
    s = scenario(raw)
    if settings.solve_record_s is not None:
        s = scenario(raw, duration=settings.solve_record_s)
    scene = build_scene(scene_config(s))
    recorded = record_periods(s, scene)
    n_arms = s.arms.count
    pick = np.linspace(0, len(recorded) - 1, max(1, settings.solve_qps // n_arms)).round()
    periods = [recorded[int(k)] for k in dict.fromkeys(pick)]
    jac = np.concatenate([p.qps.jac for p in periods])
    u = np.concatenate([p.qps.task_vel for p in periods])
    lo = np.concatenate([p.qps.lo for p in periods])
    hi = np.concatenate([p.qps.hi for p in periods])
    x_star, daqp_times, feasible = _daqp(jac, u, lo, hi)
    c = s.controller
    solvers: dict[str, tuple[np.ndarray, np.ndarray]] = {
        "RNN (16), 1 period, warm, 10 arms per call": _rnn_batched(
            periods, c.eps, c.rnn_step, s.control_dt, warm=True
        ),
        "RNN (16), 1 period, warm, 1 arm per call": _rnn_single(
            periods, c.eps, c.rnn_step, s.control_dt, warm=True
        ),
        "RNN (16), 1 period, cold (x = lam = 0)": _rnn_single(
            periods, c.eps, c.rnn_step, s.control_dt, warm=False
        ),
        "daqp (solve_exact)": (x_star, daqp_times),
    }
    mink_out = _mink(s, scene, periods)
    if "x" in mink_out:
        solvers["mink solve_ik (daqp), position task"] = (mink_out["x"], mink_out["times"])
    rows = []
    f = feasible
    for name, (x, times) in solvers.items():
        row = {"solver": name, "qps": int(f.sum())}
        # the median only: a mean would carry the first call, which compiles (numba)
        row["time_median_us"] = 1e6 * float(np.median(times))
        row |= _accuracy(x[f], x_star[f], jac[f], u[f], lo[f], hi[f])
        rows.append(row)
    extra = {k: v for k, v in mink_out.items() if k not in ("x", "times")}
    active = (np.isclose(x_star, lo, 0, 1e-9) | np.isclose(x_star, hi, 0, 1e-9)).any(1)
    return {
        "qps": len(jac),
        "infeasible": int((~f).sum()),
        "periods": len(periods),
        "with_active_bound": float(active[f].mean()),
        "rows": rows,
        "mink": extra,
    }


# ---------------------------------------------------------------------------------------
# 4. Kinematic mode
# ---------------------------------------------------------------------------------------


def bench_kinematic(settings: Settings) -> dict[str, Any]:
    raw = circle10_raw()
    s = scenario(raw, mode="kinematic")
    if settings.kinematic_s is not None:
        s = scenario(raw, mode="kinematic", duration=settings.kinematic_s)
    runs = timed_runs(s, ["rnn", "qp", "hold"], settings.reps)
    return {
        "duration_s": s.duration,
        **{f"{m}_wall_s": r["wall_per_sim_s"] * s.duration for m, r in runs.items()},
    }


# ---------------------------------------------------------------------------------------
# Machine, tables, main
# ---------------------------------------------------------------------------------------


def pin_to_one_cpu() -> int | None:
    """Pin every thread of this process to one CPU; returns it (None where unsupported)."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpu = min(os.sched_getaffinity(0))
    for tid in os.listdir("/proc/self/task"):
        os.sched_setaffinity(int(tid), {cpu})
    return cpu


def machine(cpu: int | None) -> dict[str, Any]:
    model = platform.processor()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        names = [
            ln.split(":", 1)[1].strip()
            for ln in cpuinfo.read_text().splitlines()
            if ln.startswith("model name")
        ]
        model = names[0] if names else model
    versions = {}
    for package in ("mujoco", "numpy", "numba", "daqp", "mink"):
        try:
            versions[package] = __import__(package).__version__
        except (ImportError, AttributeError):
            versions[package] = _dist_version(package)
    return {
        "cpu_model": model,
        "cpu_count": os.cpu_count(),
        "pinned_cpu": cpu,
        "python": platform.python_version(),
        "platform": platform.platform(),
        **versions,
    }


def _dist_version(package: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(package)
    except PackageNotFoundError:
        return None


def table(headers: list[str], rows: list[list[Any]]) -> str:
    """Plain-text table: first column left-aligned, the others right-aligned."""
    cells = [headers, *([_fmt(v) for v in row] for row in rows)]
    widths = [max(len(r[k]) for r in cells) for k in range(len(headers))]

    def line(row: list[str]) -> str:
        return "  ".join(
            v.ljust(w) if k == 0 else v.rjust(w)
            for k, (v, w) in enumerate(zip(row, widths, strict=True))
        )

    return "\n".join([line(cells[0]), "  ".join("-" * w for w in widths), *map(line, cells[1:])])


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.3g}" if 1e-2 <= abs(value) < 1e5 or value == 0 else f"{value:.2e}"
    return str(value)


def _spread(r: dict[str, float]) -> str:
    return f"{r['median']:.2f} [{r['min']:.2f}, {r['max']:.2f}]"


def report(results: dict[str, Any]) -> str:
    m, cl = results["machine"], results["closed_loop"]
    lines = [
        f"machine: {m['cpu_model']}, {m['cpu_count']} CPUs (pinned to {m['pinned_cpu']}), "
        f"python {m['python']}, mujoco {m['mujoco']}, numpy {m['numpy']}, numba {m['numba']}"
        + (" [quick]" if results["quick"] else ""),
        "",
        f"1. closed loop, {cl['scenario']} physics, {cl['duration_s']:g} s, "
        f"{cl['reps']} repetitions (ratios per repetition: median [min, max]):",
        table(
            ["method", "wall s / sim s", "realtime factor"],
            [
                [m, cl[f"{m}_wall_per_sim_s"], 1 / cl[f"{m}_wall_per_sim_s"]]
                for m in ("rnn", "hold", "bare")
            ],
        ),
        f"   (a) loop / bare mj_step = {_spread(cl['loop_over_bare'])} "
        f"(target <= {TARGET_LOOP_OVER_BARE}); hold / bare = {_spread(cl['hold_over_bare'])}",
        f"   (b) rnn / hold = {_spread(cl['ratio_rnn_over_hold'])} "
        f"(target <= {TARGET_RNN_OVER_HOLD})",
        f"   floor of (a): the run's controls replayed through bare mj_step (the same "
        f"trajectory) / bare = {_spread(cl['floor']['replay_over_bare'])}; with the solver's "
        f"period added, all else free: {cl['floor']['with_solver_period_over_bare']:.2f}",
    ]
    ring = results.get("ring100")
    if ring:
        lines.append(
            f"   (c) ring100, {ring['duration_s']:g} s: rnn / hold = "
            f"{_spread(ring['rnn_over_hold'])} (target <= {TARGET_RING100_RNN_OVER_HOLD}), "
            f"loop / bare = {_spread(ring['loop_over_bare'])}, realtime factor "
            f"{ring['realtime_factor_rnn']:.2f} (hold {ring['realtime_factor_hold']:.2f})"
        )
    cold = results.get("cold_start")
    if cold:
        lines.append(
            f"   (d) cold start (empty numba cache): {cold['total_s']:.1f} s = imports "
            f"{cold['import_s']:.1f} + scene {cold['scene_s']:.2f} + first run (compiles) "
            f"{cold['first_run_s']:.1f}; kernels compiled for two signatures: "
            f"{', '.join(cold['compiled_twice']) or 'none'}"
        )
    rnn_b, hold_b = cl["breakdown"]["rnn"], cl["breakdown"]["hold"]
    parts = list(dict.fromkeys([*rnn_b["parts_us"], *hold_b["parts_us"]]))
    rows = [[p, rnn_b["parts_us"].get(p, 0.0), hold_b["parts_us"].get(p, 0.0)] for p in parts]
    rows += [["  " + p, v, ""] for p, v in rnn_b["command_parts_us"].items()]
    rows.append(["loop total", rnn_b["loop_us_per_step"], hold_b["loop_us_per_step"]])
    lines += ["   where the time goes (us per control step, the reference loop instrumented):"]
    lines += [table(["part", "rnn", "hold"], rows)]
    if "scaling" not in results:
        return "\n".join(lines)
    sc = results["scaling"]
    lines += ["", "2. scaling, ring, 30% leaders, physics:"]
    lines.append(
        table(
            ["arms", "rnn s/s", "hold s/s", "RTF rnn", "command us/arm", "(rnn-hold) us/arm"],
            [
                [
                    r["arms"],
                    r["rnn_wall_per_sim_s"],
                    r["hold_wall_per_sim_s"],
                    r["realtime_factor_rnn"],
                    r["command_us_per_arm"],
                    r["difference_us_per_arm"],
                ]
                for r in sc
            ],
        )
    )
    for key, text in results["targets"].items():
        lines.append(f"   {key}: {text}")
    so = results["solve"]
    lines += [
        "",
        f"3. per-arm solve: {so['qps']} QPs from {so['periods']} periods of circle10 "
        f"({so['infeasible']} infeasible, left out; {so['with_active_bound']:.0%} with a bound "
        "active at the optimum):",
        table(
            ["solver", "median us", "|x-x*| med", "|x-x*| max", "|Jx-u| max"],
            [
                [
                    r["solver"],
                    r["time_median_us"],
                    r["dx_median_rad_s"],
                    r["dx_max_rad_s"],
                    r["residual_max_m_s"],
                ]
                for r in so["rows"]
            ],
        ),
    ]
    if "skipped" in so["mink"]:
        lines.append(f"   mink: {so['mink']['skipped']}")
    elif so["mink"]:
        lines += [
            f"   mink: configuration.update median {so['mink']['update_median_us']:.1f} us (not"
            " in the solve time). mink solves min |J dq + e|^2 + 1e-12 |dq|^2, e the SE(3) error",
            "   to p + u dt, dq = x dt, the box as inequalities: J x = u in least squares, and",
            "   the null-space part of x (which (12) fixes by least norm) is set by the 1e-12",
            "   damping against round-off in J^T J (condition ~1e11)",
        ]
    kin = results["kinematic"]
    lines += ["", f"4. kinematic mode, circle10, {kin['duration_s']:g} s:"]
    lines.append(
        table(
            ["method", "wall s"],
            [[k.removesuffix("_wall_s"), v] for k, v in kin.items() if k.endswith("_wall_s")],
        )
    )
    return "\n".join(lines)


def targets(results: dict[str, Any]) -> dict[str, str]:
    rows = {r["arms"]: r for r in results["scaling"]}
    out = {}
    if 10 in rows and 100 in rows:
        growth = rows[100]["command_us_per_arm"] / rows[10]["command_us_per_arm"]
        verdict = "met" if growth <= TARGET_PER_ARM_GROWTH else "NOT met"
        out["per-arm cost N=100 / N=10"] = (
            f"{growth:.2f} (target <= {TARGET_PER_ARM_GROWTH}: {verdict})"
        )
    if 10 in rows:
        rtf = rows[10]["realtime_factor_rnn"]
        verdict = "met" if rtf >= TARGET_REALTIME_N10 else "NOT met"
        out["realtime factor N=10"] = f"{rtf:.2f} (target >= {TARGET_REALTIME_N10}: {verdict})"
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few seconds (for tests)")
    parser.add_argument("--reps", type=int, default=None, help="repetitions (median)")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results.json")
    parser.add_argument(
        "--targets", action="store_true", help="only section 1 with ring100 and the cold start"
    )
    args = parser.parse_args(argv)
    settings = Settings.make(args.quick, args.reps)
    cpu = pin_to_one_cpu()
    results: dict[str, Any] = {"machine": machine(cpu), "quick": args.quick}
    results["settings"] = settings.__dict__
    results["closed_loop"] = bench_closed_loop(settings)
    results["ring100"] = bench_ring100(settings)
    if settings.cold_reps:  # not with --quick: it compiles every kernel anew (half a minute)
        results["cold_start"] = bench_cold_start(settings.cold_reps)
    if not args.targets:
        results["scaling"] = bench_scaling(settings)
        results["targets"] = targets(results)
        results["solve"] = bench_solve(settings)
        results["kinematic"] = bench_kinematic(settings)
    print(report(results))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
