"""Checks across keys, after the schema has checked each key on its own: the timing, the
joint bounds against the hardware, the initial joints, the graphs against the arm count,
the faults against the graphs and the duration, the path's peak speed against what the arms
can reach, and the output folder.

:func:`check_scenario` raises :class:`~iiwa_coop.errors.ConfigError` on the first error
(one line naming the key, the value and what is valid) and returns warnings: legal but
unusual choices, never raised.
"""

from __future__ import annotations

import heapq
import math
import os
from pathlib import Path
from typing import get_args

import networkx as nx
import numpy as np

from iiwa_coop.arms.plugins import arm_controllers, is_plugin
from iiwa_coop.comms.topology import check_graph
from iiwa_coop.config.schema import AnyFault, Method, Scenario, _GraphSpec
from iiwa_coop.control.bounds import velocity_bounds
from iiwa_coop.errors import ConfigError, CostError
from iiwa_coop.trajectory import max_speed_m_s
from iiwa_coop.world.arm import (
    ARM_DOF,
    HARDWARE_JOINT_LIMITS_RAD,
    HARDWARE_JOINT_SPEEDS_RAD_S,
    flange_jacobians,
)


def check_scenario(s: Scenario) -> list[str]:
    """Checks across keys. Raises ConfigError on the first error; returns warnings."""
    warnings: list[str] = []
    _check_timing(s)
    _check_payload(s)
    warnings += _check_bounds(s)
    warnings += _check_controller(s)
    q0 = initial_joints_rad(s)
    warnings += _check_topology(s)
    warnings += check_faults(s)
    _check_trajectory(s, q0)
    _check_output(s)
    warnings += _check_recording(s)
    warnings += plausibility_warnings(s)
    return warnings


def _check_timing(s: Scenario) -> None:
    ratio = s.control_dt / s.timestep
    if not math.isclose(ratio, round(ratio), rel_tol=0, abs_tol=1e-9) or round(ratio) < 1:
        raise ConfigError(
            "control_dt", s.control_dt, f"expected a whole multiple of timestep ({s.timestep})"
        )
    if s.control_dt > s.duration:
        raise ConfigError("control_dt", s.control_dt, f"expected <= duration ({s.duration})")
    if s.settle_time is not None and s.settle_time >= s.duration:
        raise ConfigError("settle_time", s.settle_time, f"expected < duration ({s.duration})")


def _check_payload(s: Scenario) -> None:
    """A box has a size, a hub none."""
    if s.payload.shape == "box" and s.payload.size is None:
        raise ConfigError("payload.size", None, "expected [x, y, z] (m) for payload.shape box")
    if s.payload.shape == "hub" and s.payload.size is not None:
        raise ConfigError(
            "payload.size", s.payload.size, "expected no size for payload.shape hub (box only)"
        )


def _check_bounds(s: Scenario) -> list[str]:
    """min < max for both bounds; a warning where they go beyond the iiwa's hardware."""
    warnings = []
    for key, (lo, hi), hardware, what in (
        ("arms.joint_limits", s.arms.joint_limits, HARDWARE_JOINT_LIMITS_RAD, "range"),
        ("arms.velocity_limits", s.arms.velocity_limits, HARDWARE_JOINT_SPEEDS_RAD_S, "top speed"),
    ):
        if lo >= hi:
            raise ConfigError(key, [lo, hi], "expected [min, max] with min < max")
        beyond = np.flatnonzero((lo < -hardware) | (hi > hardware))
        if beyond.size:
            limits = ", ".join(f"{hardware[j]:.3f}" for j in beyond)
            warnings.append(
                f"{key}: [{lo}, {hi}] goes beyond the iiwa's hardware {what} on joints "
                f"{(beyond + 1).tolist()} (+-{limits})"
            )
    return warnings


def _check_controller(s: Scenario) -> list[str]:
    """A plug-in ``controller.method`` imports, and its class, made with ``controller.params``,
    has the per-arm interface (:mod:`iiwa_coop.arms.plugins`); a built-in ignores ``params``.
    ``controller.task: pose`` is the built-in methods' (docs/pose.md)."""
    c = s.controller
    warnings = []
    if c.task == "position" and any(part.type != "hold" for part in s.trajectory.orientation):
        warnings.append(
            "trajectory.orientation: not tracked under controller.task: position (the arms "
            "follow the path's position only); set controller.task: pose to track it"
        )
    if is_plugin(c.method):
        if c.task != "position":  # a plug-in controls what it likes, from its own views
            raise ConfigError("controller.task", c.task, "position with a plug-in method")
        arm_controllers(c.method, c.params, 1)
        return warnings
    if c.method not in get_args(Method):
        names = ", ".join(repr(m) for m in get_args(Method))
        valid = f"expected one of {names} or a plug-in 'package.module:ClassName'"
        raise ConfigError("controller.method", c.method, valid)
    if c.params:
        warnings.append(
            f"controller.params: ignored by the built-in method {c.method} (only a plug-in "
            "'package.module:ClassName' takes params)"
        )
    return warnings


def initial_joints_rad(s: Scenario) -> np.ndarray:
    """The (N, 7) initial joint angles (:meth:`~iiwa_coop.config.schema.InitialJoints.draw`),
    checked against the scenario's joint bounds and the hardware range."""
    q0 = s.arms.initial_joints.draw(s.arms.count, s.seed)
    lo, hi = s.arms.joint_limits
    for arm, joint in zip(*np.nonzero((q0 < lo) | (q0 > hi)), strict=True):
        raise ConfigError(
            f"arms.initial_joints (arm {arm + 1}, joint {joint + 1})",
            round(float(q0[arm, joint]), 6),
            f"expected inside arms.joint_limits [{lo}, {hi}]",
        )
    for arm, joint in zip(*np.nonzero(np.abs(q0) > HARDWARE_JOINT_LIMITS_RAD), strict=True):
        raise ConfigError(
            f"arms.initial_joints (arm {arm + 1}, joint {joint + 1})",
            round(float(q0[arm, joint]), 6),
            f"expected inside the iiwa's hardware range +-{HARDWARE_JOINT_LIMITS_RAD[joint]:.4f}",
        )
    return q0


def _check_topology(s: Scenario) -> list[str]:
    warnings: list[str] = []
    for key, _, entry in s.graph_entries():
        if (entry.edges is None) == (entry.graph is None):
            raise ConfigError(key, "edges and graph", "expected exactly one of edges or graph")
        edges = entry.edges if entry.edges is not None else s.edge_list(entry)
        warnings += check_graph(s.arms.count, edges, entry.leaders, key)
    previous = 0.0
    for k, sw in enumerate(s.topology.switches):
        if not previous < sw.at < s.duration:
            raise ConfigError(
                f"topology.switches[{k}].at",
                sw.at,
                f"expected increasing switch times inside the run ({previous}, {s.duration})",
            )
        previous = sw.at
    for key, _, entry in s.graph_entries():
        ok, message = s.graph(entry).gain_condition(s.observer.k1, s.observer.k2)
        if not ok:
            warnings.append(f"{key}: {message}")
    return warnings


def _check_trajectory(s: Scenario, q0: np.ndarray) -> None:
    """The path's peak speed must be reachable by every arm at its initial joints in every
    direction, inside the joint-speed bounds (12c); later in the run it is counted instead
    (``infeasible_steps``), as it depends on where the arms go."""
    if s.trajectory.type == "line" and not np.any(s.trajectory.direction):
        raise ConfigError(
            "trajectory.direction", s.trajectory.direction, "expected a nonzero vector"
        )
    if s.controller.method == "hold":
        return
    with np.errstate(over="ignore", invalid="ignore"):
        peak = max_speed_m_s(s.trajectory.build(), s.duration)
    if not math.isfinite(peak):
        raise ConfigError(
            "trajectory (peak speed, m/s)",
            peak,
            "expected a finite speed; lengthen trajectory.period or shrink the path",
        )
    (q_min, q_max), (v_min, v_max) = s.arms.joint_limits, s.arms.velocity_limits
    lo, hi = velocity_bounds(q0, q_min, q_max, v_min, v_max, s.controller.alpha)
    jac = flange_jacobians(q0)
    reach = [worst_direction_speed_m_s(jac[i], lo[i], hi[i]) for i in range(len(q0))]
    arm = int(np.argmin(reach))
    if peak > reach[arm]:
        raise ConfigError(
            "trajectory (peak speed, m/s)",
            round(peak, 6),
            f"expected <= {reach[arm]:.6g} m/s, the speed arm {arm + 1} can reach in its worst "
            f"direction at its initial joints inside arms.velocity_limits "
            f"{s.arms.velocity_limits} and the escape bounds (12c, controller.alpha = "
            f"{s.controller.alpha:g}); slow the trajectory or widen arms.velocity_limits",
        )


def worst_direction_speed_m_s(jac: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """The largest speed s such that every task velocity v with ``|v| <= s`` is J x for some
    lo <= x <= hi: the distance from 0 to the boundary of the zonotope {J x}.

    That distance is the least support h(n) = sum_k max(n.J_k lo_k, n.J_k hi_k) over the
    zonotope's facet normals, which in 3-D are the unit cross products +-(J_a x J_b) of
    pairs of columns. 0 when the zonotope is flat (J loses rank) or 0 is not inside it.
    """
    cols = np.asarray(jac, float).T
    a, b = np.triu_indices(len(cols), k=1)
    normals = np.cross(cols[a], cols[b])
    length = np.linalg.norm(normals, axis=1)
    keep = length > 1e-12 * max(float(length.max()), 1e-300)
    if not keep.any():
        return 0.0
    proj = (normals[keep] / length[keep, None]) @ cols.T
    up = np.maximum(proj * lo, proj * hi).sum(axis=1)
    down = np.maximum(-proj * lo, -proj * hi).sum(axis=1)
    return max(0.0, float(min(up.min(), down.min())))


RUN_FOLDER_SUFFIX_CHARS = len("-20260101-120000-999")  # what new_run_folder adds to name


def _check_output(s: Scenario) -> None:
    """``output.dir`` names a folder this user can write (``~`` expanded), whose path and
    run folder names fit the file system's limits."""
    if not s.output.dir.strip():
        raise ConfigError("output.dir", s.output.dir, "expected a folder name (not empty)")
    if "\0" in s.output.dir:
        raise ConfigError("output.dir", s.output.dir, "expected a folder name without a null byte")
    try:
        target = Path(s.output.dir).expanduser()
    except RuntimeError:  # ~name of no user here
        valid = "expected a folder; '~user' must name a user of this machine (or write the path)"
        raise ConfigError("output.dir", s.output.dir, valid) from None
    name_max = _name_max(target)
    for part in target.parts:
        if len(os.fsencode(part)) > name_max:
            raise ConfigError(
                "output.dir", s.output.dir, f"expected folder names of at most {name_max} bytes"
            )
    if len(os.fsencode(s.name)) + RUN_FOLDER_SUFFIX_CHARS > name_max:
        limit = name_max - RUN_FOLDER_SUFFIX_CHARS
        raise ConfigError(
            "name", s.name, f"expected at most {limit} bytes (the run folder adds a timestamp)"
        )
    try:
        probe = target.absolute()
        while not probe.exists():
            probe = probe.parent
        writable = probe.is_dir() and os.access(probe, os.W_OK)
    except OSError as err:
        valid = f"expected a usable path ({err.strerror})"
        raise ConfigError("output.dir", s.output.dir, valid) from None
    if not writable:
        raise ConfigError("output.dir", s.output.dir, "expected a folder this user can write")


def _name_max(path: Path) -> int:
    """The longest file name (bytes) where ``path`` would be created (255 if unknown)."""
    probe = path.absolute()
    for folder in (probe, *probe.parents):
        try:
            return int(os.pathconf(folder, "PC_NAME_MAX"))
        except (OSError, ValueError):
            continue
    return 255


MIN_RECORDED_ROWS = 10


def _check_recording(s: Scenario) -> list[str]:
    """Enough recorded rows for the metrics, and a steady-state window that holds some."""
    periods = round(s.duration / s.control_dt)
    every = s.output.record_every
    rows = -(-periods // every)
    if every > 1 and rows < min(MIN_RECORDED_ROWS, periods):
        most = max(1, periods // MIN_RECORDED_ROWS)
        raise ConfigError(
            "output.record_every",
            every,
            f"expected at most {most}, so that at least {MIN_RECORDED_ROWS} of the {periods} "
            "control periods are recorded",
        )
    last_row_s = (rows - 1) * every * s.control_dt
    if s.settle_time_s > last_row_s + 1e-12:
        return [
            f"settle_time: {s.settle_time_s:g} s is after the last recorded period "
            f"(t = {last_row_s:g} s): the steady-state window is empty, so the metrics cover "
            "the whole run (summary.json: metrics_window_s)"
        ]
    return []


# Ranges outside which a value, legal as it is, describes no real set-up: a warning.
RATED_PAYLOAD_PER_ARM_KG = 7.0  # the iiwa 7's rated payload
PLAUSIBLE_ACTUATOR_KV = (1.0, 1e5)
PLAUSIBLE_JITTER_M = 0.2


MAX_JITTER_M = 100.0  # beyond, MuJoCo's compiler fails on the scene's size


def plausibility_warnings(s: Scenario) -> list[str]:
    """Physically absurd values, kept (a user may mean them) but named with the range that
    makes sense; refused where the scene could not even be built."""
    if s.arms.placement_jitter > MAX_JITTER_M:
        raise ConfigError(
            "arms.placement_jitter",
            s.arms.placement_jitter,
            f"expected <= {MAX_JITTER_M:g} m (plausible: 0 to {PLAUSIBLE_JITTER_M:g} m)",
        )
    warnings = []
    heaviest = RATED_PAYLOAD_PER_ARM_KG * s.arms.count
    if s.payload.mass > 10 * heaviest:
        warnings.append(
            f"payload.mass: {s.payload.mass:g} kg is more than ten times what {s.arms.count} "
            f"iiwa 7 arms are rated to carry ({heaviest:g} kg, 7 kg each); plausible: "
            f"{MIN_PLAUSIBLE_PAYLOAD_KG:g} to {heaviest:g} kg"
        )
    lo, hi = PLAUSIBLE_ACTUATOR_KV
    if not lo <= s.arms.actuator_kv <= hi:
        warnings.append(
            f"arms.actuator_kv: {s.arms.actuator_kv:g} is outside the plausible range "
            f"{lo:g} to {hi:g} (N m s/rad): the arms will not follow their commands"
        )
    if s.arms.placement_jitter > PLAUSIBLE_JITTER_M:
        warnings.append(
            f"arms.placement_jitter: {s.arms.placement_jitter:g} m is outside the plausible "
            f"range 0 to {PLAUSIBLE_JITTER_M:g} m: the bases are placed that far from their ring"
        )
    for k, fault in enumerate(s.faults):
        if fault.type == "packet_loss" and fault.probability >= 1.0 and fault.edges is None:
            start, end = fault.window_s(s.duration)
            if start <= 0.0 and end >= s.duration:
                warnings.append(
                    f"faults[{k}].probability: 1 on every link for the whole run: no message "
                    "ever crosses the network (plausible: below 1)"
                )
    return warnings


MIN_PLAUSIBLE_PAYLOAD_KG = 0.01


# ------------------------------------------------------------------------------------- cost

MAX_PHYSICS_STEPS = 10**8
MAX_CONTROL_PERIODS = 10**8
MAX_RNN_STEPS = 10**9  # arms x periods x RNN sub-steps (with controller.rnn_step)
RNN_STEPS_CAP_PER_ARM = 20_000  # rnn.MAX_STEPS_PER_ARM: the sub-steps of one arm and period
ROW_BYTES_PER_ARM = 540  # measured: 280 (kinematic) to 536 (physics with faults)
ROW_BYTES_FIXED = 200
REACH_SAMPLE_STEP_M = 1e-3  # the reachability check's target moves at most this far between
REACH_MAX_SAMPLE_S = 0.05  # two samples, and its samples are at most this far apart in time
MAX_REACH_SAMPLES = 10**6  # arms x samples: measured 50 us and 290 B each (circle10)


def reach_samples(s: Scenario) -> float:
    """How many samples of the path the reachability check takes per arm (run.reach): one
    per REACH_MAX_SAMPLE_S, or closer, so that the target moves at most REACH_SAMPLE_STEP_M
    between two; inf for a path whose peak speed is not finite."""
    with np.errstate(over="ignore", invalid="ignore"):
        speed = max_speed_m_s(s.trajectory.build(), s.duration)
    if not math.isfinite(speed):
        return math.inf
    step_s = (
        min(REACH_MAX_SAMPLE_S, REACH_SAMPLE_STEP_M / speed) if speed > 0 else REACH_MAX_SAMPLE_S
    )
    return math.ceil(s.duration / step_s) + 1


def estimate_cost(s: Scenario) -> dict[str, float]:
    """What a run of ``s`` will take: physics steps, control periods, recorded rows, the
    recorder's memory (bytes), RNN sub-steps (with ``controller.rnn_step``; else adaptive,
    not counted), video frames, and the samples of the reachability check that comes
    before (arms x :func:`reach_samples`)."""
    periods = round(s.duration / s.control_dt)
    rows = -(-periods // s.output.record_every)
    rnn = 0
    if s.controller.rnn_step is not None and s.controller.method in ("rnn", "no_feedback"):
        per_period = min(math.ceil(s.control_dt / s.controller.rnn_step), RNN_STEPS_CAP_PER_ARM)
        rnn = periods * s.arms.count * per_period
    return {
        "physics_steps": periods * s.steps_per_control if s.mode == "physics" else 0,
        "control_periods": periods,
        "recorded_rows": rows,
        "recorder_bytes": rows * (ROW_BYTES_FIXED + ROW_BYTES_PER_ARM * s.arms.count),
        "rnn_steps": rnn,
        "video_frames": math.ceil(s.duration * s.output.fps) if s.output.video else 0,
        "reach_samples": s.arms.count * reach_samples(s),
    }


def memory_bytes() -> int:
    """This machine's physical memory (bytes); 8 GiB if it cannot be told."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (OSError, ValueError, AttributeError):
        return 8 << 30


def cost_limits() -> dict[str, float]:
    return {
        "physics_steps": MAX_PHYSICS_STEPS,
        "control_periods": MAX_CONTROL_PERIODS,
        "recorder_bytes": memory_bytes() // 2,
        "rnn_steps": MAX_RNN_STEPS,
        "video_frames": MAX_CONTROL_PERIODS,
        "reach_samples": MAX_REACH_SAMPLES,
    }


def describe_cost(cost: dict[str, float]) -> str:
    return (
        f"{cost['physics_steps']:.3g} physics steps, {cost['control_periods']:.3g} control "
        f"periods, {cost['recorded_rows']:.3g} recorded rows ({_size(cost['recorder_bytes'])} "
        f"recorder), {cost['rnn_steps']:.3g} fixed RNN sub-steps, "
        f"{cost['video_frames']:.3g} video frames, {cost['reach_samples']:.3g} reachability "
        "samples"
    )


def _size(n_bytes: float) -> str:
    for unit, scale in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n_bytes >= scale:
            return f"{n_bytes / scale:.3g} {unit}"
    return f"{n_bytes:.0f} B"


_COST_KEYS = {
    "physics_steps": "duration / timestep",
    "control_periods": "duration / control_dt",
    "recorder_bytes": "duration / control_dt / output.record_every x arms.count",
    "rnn_steps": "controller.rnn_step",
    "video_frames": "duration x output.fps",
    "reach_samples": "duration x arms.count (reachability check: a sample per 0.05 s or 1 mm)",
}


_COST_NAMES = {
    "physics_steps": "physics steps",
    "control_periods": "control periods",
    "recorder_bytes": "of recorder memory",
    "rnn_steps": "RNN sub-steps",
    "video_frames": "video frames",
    "reach_samples": "reachability samples",
}


def check_cost(s: Scenario) -> dict[str, float]:
    """The estimate of :func:`estimate_cost`; CostError where it passes a limit."""
    cost, limits = estimate_cost(s), cost_limits()
    for key, limit in limits.items():
        if cost[key] > limit:
            shown = _size(limit) if key == "recorder_bytes" else f"{limit:.3g}"
            value = _size(cost[key]) if key == "recorder_bytes" else f"{cost[key]:.3g}"
            raise CostError(
                _COST_KEYS[key],
                f"{value} {_COST_NAMES[key]}",
                f"expected at most {shown}; pass --force to run it anyway",
            )
    return cost


# ------------------------------------------------------------------------------------ faults


def check_faults(s: Scenario) -> list[str]:
    """Check ``s.faults`` against the arms, graphs and duration; raise ConfigError on the
    first error, return warnings (faults with no effect, components left without a leader)."""
    n, duration = s.arms.count, s.duration
    entries = [entry for _, _, entry in s.graph_entries()]
    graph_edges = {(min(a, b), max(a, b)) for entry in entries for a, b in s.edge_list(entry)}
    leaders_ever = {a for entry in entries for a in entry.leaders}
    centralized = s.controller.method == "centralized"
    warnings: list[str] = []
    for k, fault in enumerate(s.faults):
        key = f"faults[{k}]"
        _check_window(key, fault, duration)
        if fault.type == "link_down":
            edges = [(f"{key}.edge", fault.edge)]
        elif fault.type == "packet_loss":
            edges = [(f"{key}.edges[{m}]", e) for m, e in enumerate(fault.edges or [])]
        else:
            edges = []
        for edge_key, edge in edges:
            _check_edge(edge_key, edge, n)
            if (min(edge), max(edge)) not in graph_edges:
                warnings.append(f"{edge_key}: {edge} is never an edge of the graph; no effect")
        if fault.type in ("leader_loss", "actuator_fault"):
            _check_id(f"{key}.arm", fault.arm, n, "arm")
        if fault.type == "actuator_fault":
            _check_id(f"{key}.joint", fault.joint, ARM_DOF, "joint")
        if fault.type == "leader_loss" and not centralized and fault.arm not in leaders_ever:
            warnings.append(f"{key}.arm: arm {fault.arm} is never a leader; no effect")
        if fault.type == "delay" and fault.steps * s.control_dt >= duration:
            raise ConfigError(
                f"{key}.steps", fault.steps, f"expected a delay shorter than the run ({duration} s)"
            )
    return warnings + _leaderless_warnings(s)


def _check_window(key: str, fault: AnyFault, duration_s: float) -> None:
    start, end = fault.window_s(duration_s)
    start_key = f"{key}.at" if fault.type == "leader_loss" else f"{key}.from"
    if not 0.0 <= start < duration_s:
        raise ConfigError(start_key, start, f"expected a time inside the run [0, {duration_s})")
    if not start < end <= duration_s:
        raise ConfigError(
            f"{key}.to", end, f"expected from ({start:g}) < to <= duration ({duration_s:g})"
        )


def _check_id(key: str, value: int, count: int, what: str) -> None:
    if not 1 <= value <= count:
        raise ConfigError(key, value, f"expected a {what} id, an integer in 1..{count}")


def _check_edge(key: str, edge: list[int], n_arms: int) -> None:
    for value in edge:
        if not 1 <= value <= n_arms:
            raise ConfigError(key, edge, f"expected a pair [i, j] of arm ids in 1..{n_arms}")
    if edge[0] == edge[1]:
        raise ConfigError(key, edge, "expected two different arms (no self-loops)")


def _leaderless_warnings(s: Scenario) -> list[str]:
    """Components that link_down and leader_loss faults leave without a leader, per interval
    over which the graph, the links down and the leaders lost are all constant. One sweep
    over the intervals in time order, the faults in force kept as they start and end: the
    work grows as (intervals) x (the graph's size), not with the faults' count squared."""
    cuts = [
        (*f.window_s(s.duration), i, f)
        for i, f in enumerate(s.faults)
        if f.type in ("link_down", "leader_loss")
    ]
    if not cuts:
        return []
    graphs = [_team_graph(s, entry) for _, _, entry in s.graph_entries()]
    starts = [t for _, t, _ in s.graph_entries()]
    times = sorted({*starts, *(t for start, end, _, _ in cuts for t in (start, end))})
    times = [t for t in times if t < s.duration]
    pending = sorted(cuts, key=lambda cut: cut[0])
    started = 0
    active: dict[int, AnyFault] = {}
    ends: list[tuple[float, int]] = []
    warnings = []
    for a, b in zip(times, [*times[1:], s.duration], strict=True):
        while started < len(pending) and pending[started][0] <= a:
            _, end, i, fault = pending[started]
            active[i] = fault
            heapq.heappush(ends, (end, i))
            started += 1
        while ends and ends[0][0] <= a:
            active.pop(heapq.heappop(ends)[1], None)
        if not active:
            continue
        k = int(np.searchsorted(starts, a, side="right")) - 1
        graph = graphs[k].copy()
        graph.remove_edges_from(
            (min(f.edge), max(f.edge)) for f in active.values() if f.type == "link_down"
        )
        lost = {f.arm for f in active.values() if f.type == "leader_loss"}
        leaders = set(graph.graph["leaders"]) - lost
        for component in nx.connected_components(graph):
            if not component & leaders:
                warnings.append(
                    f"faults: for {a:g} s <= t < {b:g} s arms {sorted(component)} have no leader "
                    f"in their component ({_named_faults(sorted(active))}): they cannot learn "
                    "the command and will drift"
                )
    return warnings


def _team_graph(s: Scenario, entry: _GraphSpec) -> nx.Graph:
    """The undirected graph of one schedule entry, its leaders in ``graph["leaders"]`` (every
    arm under the centralized method)."""
    graph = nx.Graph(leaders=entry.leaders)
    if s.controller.method == "centralized":
        graph.graph["leaders"] = list(range(1, s.arms.count + 1))
    graph.add_nodes_from(range(1, s.arms.count + 1))
    graph.add_edges_from((min(p), max(p)) for p in s.edge_list(entry))
    return graph


def _named_faults(indices: list[int], shown: int = 4) -> str:
    """``faults[1], faults[3]``, or the first ``shown`` of them and how many more."""
    names = ", ".join(f"faults[{i}]" for i in indices[:shown])
    return names if len(indices) <= shown else f"{names} and {len(indices) - shown} more"
