"""Rerun recordings of finished runs and sweeps: ``run.rrd``, to scrub through in 3-D.

A recording is made from what a run folder holds (``scenario.yaml``, ``timeseries.npz``,
``summary.json``) and the scene the scenario builds; it never runs anything. Everything
sits on one time line, ``sim_time`` (the simulated seconds of each recorded period):

- ``scene/``: the arms' links as the scene's own capsules and cylinders, each body posed per
  recorded period by ``mj_kinematics`` from the recorded joints (and, in physics mode, the
  payload's recorded pose; in kinematic mode the payload follows the flanges' mean); the
  flanges, leaders marked; the payload's trace; the desired path ``p_0(0) + d_0(t)``.
- ``graph/``: the communication graph in force (the schedule's edges less the links a
  ``link_down`` fault cuts), arms as nodes, leaders (who hear the command, node 0) marked.
- ``signals/<name>_<unit>``: the figures' time series, one line per arm where they are per
  arm, the unit in the name and in the view's title; ``faults/``: each fault's window (1 in
  force, 0 not) and a text log of the windows and the topology switches.

Series go in with ``send_columns`` (one call per entity, not one per period), so a
10 000-period run exports in seconds. ``rerun`` (the extra ``pip install -e '.[rerun]'``)
is imported only here, when a recording is written.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from iiwa_coop.comms.faults import FaultPlan, fault_windows
from iiwa_coop.comms.topology import Schedule
from iiwa_coop.config import Scenario, load_scenario
from iiwa_coop.errors import ConfigError, EnvironmentProblem
from iiwa_coop.results import outputs
from iiwa_coop.results.metrics import (
    flange_targets,
    orientation_error,
    stretch,
    tracking_error,
)
from iiwa_coop.results.plots import arm_colours, graph_layout
from iiwa_coop.results.replay import LEADER_RGBA, TRACE_RGBA
from iiwa_coop.results.rollout import Rollout

if TYPE_CHECKING:
    import rerun as rr

    from iiwa_coop.world.scene import Scene

RECORDING_FILE = "run.rrd"
TIMELINE = "sim_time"
APPLICATION_ID = "iiwa-coop"
INSTALL_HINT = "pip install -e '.[rerun]'"
LINK_RGBA = (0.72, 0.74, 0.78, 1.0)
PAYLOAD_RGBA = (0.35, 0.55, 0.85, 1.0)
DESIRED_RGBA = (0.1, 0.1, 0.1, 1.0)
FLANGE_RADIUS_M = 0.02
LEADER_RADIUS_M = 0.035


@dataclass
class RunData:
    """What a finished run folder holds: its resolved scenario, time series and metrics."""

    name: str
    scenario: Scenario
    series: dict[str, np.ndarray]
    metrics: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Signal:
    """One plotted time series: ``values`` (T, k), one line per column (``names``)."""

    key: str  # the entity's last part, with its unit: ``tracking_error_m``
    title: str  # the view's title, with its unit
    values: np.ndarray
    names: tuple[str, ...]


def import_rerun() -> Any:
    """The ``rerun`` module, or EnvironmentProblem (exit 3) saying how to install it."""
    try:
        import rerun
    except ImportError:
        raise EnvironmentProblem(
            f"the Rerun export needs rerun-sdk, which is not installed: {INSTALL_HINT}"
        ) from None
    return rerun


def read_run(folder: str | os.PathLike, scenario: Scenario | None = None) -> RunData:
    """A run folder's ``scenario.yaml`` (or ``scenario``, where the folder has none),
    ``timeseries.npz`` and ``summary.json``. ConfigError naming the folder if one is
    missing or unreadable."""
    path = Path(folder)
    npz = path / "timeseries.npz"
    if not npz.is_file() or (scenario is None and not (path / "scenario.yaml").is_file()):
        raise ConfigError(
            "RUN_DIR", str(folder), "expected a run folder holding scenario.yaml and timeseries.npz"
        )
    if scenario is None:
        scenario, _ = load_scenario(path / "scenario.yaml")
    try:
        with np.load(npz, allow_pickle=False) as arrays:
            series = {k: arrays[k] for k in arrays.files}
        summary = path / "summary.json"
        metrics = json.loads(summary.read_text()) if summary.is_file() else {}
    except (OSError, ValueError) as err:
        raise ConfigError("RUN_DIR", str(folder), f"expected readable run files ({err})") from None
    if not len(series.get("t", ())):
        raise ConfigError(
            "RUN_DIR", str(folder), "expected a run that recorded at least one period"
        )
    return RunData(path.name, scenario, series, metrics if isinstance(metrics, dict) else {})


# ---------------------------------------------------------------------------------- signals


def signals(run: RunData) -> list[Signal]:
    """The figures' series of a run, in ``report.md``'s order of its figures, then the
    clearance, the QP's infeasible periods, the network's counts and the fault windows."""
    s, series = run.scenario, run.series
    arms = tuple(f"arm {i + 1}" for i in range(s.arms.count))
    out: list[Signal] = []

    def add(key: str, title: str, values: np.ndarray, names: tuple[str, ...] = arms) -> None:
        out.append(Signal(key, title, np.asarray(values, np.float64), names))

    if "lam" in series:
        lam = series["lam"]
        names = tuple(f"arm {i + 1} {'xyz'[k]}" for i in range(lam.shape[1]) for k in range(3))
        add("lambda", "RNN costate λ (7) (m/s)", lam.reshape(len(lam), -1), names)
    if "vhat" in series:
        error = np.linalg.norm(series["vhat"] - series["v_d"][:, None, :], axis=-1)
        add("observer_error_m_s", "observer error |v̂_i - v_d| (m/s)", error)
    rollout = Rollout(s, series, grasp_lever_m=_lever(run))
    add("tracking_error_m", "tracking error |d_i - d_0| (m)", _tracking(rollout))
    if "formation_error" in series:
        formation = np.linalg.norm(series["formation_error"], axis=-1)
        add("formation_error_m", "formation error |e_i| (9) (m)", formation)
    if "equality_residual" in series:
        add("equality_residual_m_s", "equality residual (m/s)", series["equality_residual"])
    if "weld_force" in series:
        add("payload_stretch_m", "payload stretch (m)", stretch(series)[:, None], ("stretch",))
        add("weld_force_n", "weld force (N)", series["weld_force"])
    if "internal_wrench" in series:
        internal = np.linalg.norm(series["internal_wrench"][..., :3], axis=-1)
        add("internal_force_n", "internal force (N)", internal)
    if "ee_quat" in series:
        rot_d = s.trajectory.build().rotation(series["t"])
        add("orientation_error_rad", "flange orientation error (rad)",
            orientation_error(series["ee_quat"], rot_d))  # fmt: skip
    for key in sorted(k for k in series if k.startswith("clearance")):
        values = series[key].reshape(len(series[key]), -1)
        names = arms if values.shape[1] == len(arms) else tuple(map(str, range(values.shape[1])))
        add(key if key.endswith("_m") else f"{key}_m", f"{key} (m)", values, names)
    if "infeasible" in series:
        add("infeasible", "QP (12) infeasible (1: yes)", series["infeasible"])
    for key in ("links_up", "messages_lost"):
        if key in series:
            title = {"links_up": "messages sent (links up)", "messages_lost": "messages lost"}
            add(key, f"{title[key]} (count)", series[key][:, None], (key.replace("_", " "),))
    if "fault_active" in series:
        labels = tuple(w.label for w in fault_windows(s))
        add("fault_active", "faults in force (1: yes)", series["fault_active"], labels)
    return out


def _lever(run: RunData) -> np.ndarray | None:
    """The pose task's lever arms o_i (N, 3) m, from summary.json, else recomputed."""
    if run.scenario.controller.task != "pose":
        return None
    lever = run.metrics.get("grasp_lever_m")
    if lever is not None:
        return np.asarray(lever, float)
    centre = run.series.get("payload_pos", run.series["ee_pos"].mean(axis=1))[0]
    return run.series["ee_pos"][0] - centre


def _tracking(rollout: Rollout) -> np.ndarray:
    return tracking_error(rollout.series, flange_targets(rollout))


# ------------------------------------------------------------------------------------ scene


@dataclass(frozen=True)
class _Body:
    path: str  # entity path under scene/
    body_id: int
    rgba: tuple[float, ...]


def _bodies(scene: Scene, prefix: str) -> list[_Body]:
    """Every body of the scene with a capsule or cylinder: the world's (the pedestals),
    the arms' links and the payload, each with its entity path."""
    model = scene.model
    out = []
    for b in range(model.nbody):
        geoms = range(model.body_geomadr[b], model.body_geomadr[b] + model.body_geomnum[b])
        kinds = {int(model.geom_type[g]) for g in geoms}
        if not kinds & {mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_CYLINDER}:
            continue
        name = model.body(b).name or f"body{b}"
        rgba = PAYLOAD_RGBA if b == scene.payload_body_id else LINK_RGBA
        out.append(_Body(f"{prefix}scene/{name}", b, rgba))
    return out


def _log_geometry(rec: rr.RecordingStream, rr: Any, scene: Scene, bodies: list[_Body]) -> None:
    """Each body's capsules and cylinders, static, in the body's frame (MuJoCo's sizes:
    radius and half length; a Rerun capsule starts at its origin, a cylinder is centred)."""
    model = scene.model
    for body in bodies:
        first, count = model.body_geomadr[body.body_id], model.body_geomnum[body.body_id]
        for kind, archetype in (
            (mujoco.mjtGeom.mjGEOM_CAPSULE, "capsules"),
            (mujoco.mjtGeom.mjGEOM_CYLINDER, "cylinders"),
        ):
            ids = [g for g in range(first, first + count) if model.geom_type[g] == kind]
            if not ids:
                continue
            radius, half = model.geom_size[ids, 0], model.geom_size[ids, 1]
            rot = np.array([_mat(model.geom_quat[g]) for g in ids])
            quat_xyzw = model.geom_quat[ids][:, [1, 2, 3, 0]]
            pos = model.geom_pos[ids]
            if archetype == "capsules":
                start = pos - half[:, None] * rot[:, :, 2]  # the geom's own z axis
                shape = rr.Capsules3D(
                    lengths=2 * half, radii=radius, translations=start,
                    quaternions=quat_xyzw, colors=[body.rgba] * len(ids), fill_mode="solid",
                )  # fmt: skip
            else:
                shape = rr.Cylinders3D(
                    lengths=2 * half, radii=radius, centers=pos,
                    quaternions=quat_xyzw, colors=[body.rgba] * len(ids), fill_mode="solid",
                )  # fmt: skip
            rec.log(f"{body.path}/{archetype}", shape, static=True)


def _mat(quat_wxyz: np.ndarray) -> np.ndarray:
    out = np.empty(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat_wxyz, float))
    return out.reshape(3, 3)


def body_poses(
    scene: Scene, series: dict[str, np.ndarray], body_ids: list[int]
) -> tuple[np.ndarray, np.ndarray]:
    """(T, B, 3) positions and (T, B, 4) wxyz quaternions of ``body_ids`` per recorded
    period, from MuJoCo's forward kinematics of the recorded joints and payload pose."""
    model, data = scene.model, scene.make_data()
    q, n = series["q"], len(series["t"])
    adr = scene.payload_qpos_adr
    if "payload_pos" in series:
        payload = np.concatenate([series["payload_pos"], series["payload_quat"]], axis=1)
    else:  # kinematic mode: the payload moves with the flanges' mean, unturned
        centre = series["ee_pos"].mean(axis=1)
        home = data.qpos[adr : adr + 7].copy()
        payload = np.tile(home, (n, 1))
        payload[:, :3] += centre - centre[0]
    pos, quat = np.empty((n, len(body_ids), 3)), np.empty((n, len(body_ids), 4))
    for k in range(n):
        data.qpos[scene.qpos_adr] = q[k]
        data.qpos[adr : adr + 7] = payload[k]
        mujoco.mj_kinematics(model, data)
        pos[k], quat[k] = data.xpos[body_ids], data.xquat[body_ids]
    return pos, quat


# ---------------------------------------------------------------------------------- logging


def log_run(
    rec: rr.RecordingStream, run: RunData, scene: Scene, schedule: Schedule, prefix: str = ""
) -> list[Signal]:
    """Log one run under ``prefix`` (``""`` or ``runs/<id>/``); returns its signals."""
    rr = import_rerun()
    series = run.series
    time = [rr.TimeColumn(TIMELINE, duration=series["t"])]
    bodies = _bodies(scene, prefix)
    _log_geometry(rec, rr, scene, bodies)
    pos, quat = body_poses(scene, series, [b.body_id for b in bodies])
    fixed = scene.model.body_weldid == 0  # welded to the world: one pose, static
    for k, body in enumerate(bodies):
        xyzw = quat[:, k][:, [1, 2, 3, 0]]
        if fixed[body.body_id]:
            pose = rr.Transform3D(translation=pos[0, k], quaternion=xyzw[0])
            rec.log(body.path, pose, static=True)
            continue
        columns = rr.Transform3D.columns(translation=pos[:, k], quaternion=xyzw)
        rec.send_columns(body.path, indexes=time, columns=columns)
    _log_paths(rec, rr, run, prefix)
    _log_flanges(rec, rr, run, prefix, time)
    _log_graph(rec, rr, run, schedule, prefix)
    _log_fault_events(rec, rr, run, schedule, prefix)
    found = signals(run)
    for signal in found:
        path = f"{prefix}signals/{signal.key}"
        colours = _line_colours(signal)
        rec.log(path, rr.SeriesLines(names=list(signal.names), colors=colours), static=True)
        rec.send_columns(path, indexes=time, columns=rr.Scalars.columns(scalars=signal.values))
    return found


def _line_colours(signal: Signal) -> np.ndarray:
    per = signal.values.shape[1]
    colours = arm_colours(max(per, 1))[:, :3]
    return np.round(255 * colours).astype(np.uint8)


def _payload_path(series: dict[str, np.ndarray]) -> np.ndarray:
    return series["payload_pos"] if "payload_pos" in series else series["ee_pos"].mean(axis=1)


def _log_paths(rec: rr.RecordingStream, rr: Any, run: RunData, prefix: str) -> None:
    """The desired path ``p_0(0) + d_0(t)`` and the payload's recorded trace, static, whole
    (the payload's body moves along the trace)."""
    series = run.series
    payload = _payload_path(series)
    desired = payload[0] + series["r_d"]
    for name, line, colour, radius in (
        ("desired_path", desired, DESIRED_RGBA, 0.002),
        ("payload_trace", payload, TRACE_RGBA, 0.003),
    ):
        rec.log(
            f"{prefix}scene/{name}",
            rr.LineStrips3D([line], colors=[colour], radii=radius),
            static=True,
        )


def _log_flanges(
    rec: rr.RecordingStream, rr: Any, run: RunData, prefix: str, time: list[Any]
) -> None:
    """The flanges per period, labelled with their arm; leaders in the video's colour,
    bigger, from the recorded ``leaders`` (else the topology's)."""
    series = run.series
    n_rows, n_arms = series["ee_pos"].shape[:2]
    leaders = series.get("leaders")
    if leaders is None:
        leaders = np.tile(_topology_leaders(run), (n_rows, 1))
    base = np.round(255 * arm_colours(n_arms)[:, :3]).astype(np.uint8)
    leader = np.round(255 * np.asarray(LEADER_RGBA[:3])).astype(np.uint8)
    colours = np.where(leaders[..., None], leader, base[None])
    radii = np.where(leaders, LEADER_RADIUS_M, FLANGE_RADIUS_M)
    labels = [f"{i + 1}" for i in range(n_arms)]
    path = f"{prefix}scene/flanges"
    rec.log(path, rr.Points3D.from_fields(labels=labels), static=True)
    columns = rr.Points3D.columns(
        positions=series["ee_pos"].reshape(-1, 3),
        colors=colours.reshape(-1, 3),
        radii=radii.reshape(-1).astype(np.float32),
    ).partition([n_arms] * n_rows)
    rec.send_columns(path, indexes=time, columns=columns)


def _topology_leaders(run: RunData) -> np.ndarray:
    s = run.scenario
    mask = np.zeros(s.arms.count, bool)
    mask[[i - 1 for i in s.topology.leaders]] = True
    return mask


def _graph_states(
    run: RunData, schedule: Schedule
) -> Iterator[tuple[float, list[tuple[int, int]], np.ndarray]]:
    """``(t, edges in force, leaders)`` at each recorded period where either changes:
    the schedule's edges less those a link_down fault cuts, 0-based."""
    s, series = run.scenario, run.series
    plan = FaultPlan.from_scenario(s, schedule)
    pairs = schedule.message_pairs
    leaders_rec = series.get("leaders")
    last: tuple[Any, ...] | None = None
    for k, t in enumerate(series["t"]):
        step = plan.step_of(float(t))
        topo = schedule.at(float(t))
        cut = {_undirected(a, b) for a, b in pairs[~plan.links_up(step)]}
        edges = [e for e in (_undirected(a, b) for a, b in topo.edges) if e not in cut]
        leaders = topo.leaders & ~plan.lost_leaders(step) if leaders_rec is None else leaders_rec[k]
        key = (tuple(edges), leaders.tobytes())
        if key != last:
            last = key
            yield float(t), edges, leaders


def _undirected(a: int, b: int) -> tuple[int, int]:
    return (int(min(a, b)), int(max(a, b)))


def _log_graph(
    rec: rr.RecordingStream, rr: Any, run: RunData, schedule: Schedule, prefix: str
) -> None:
    """The communication graph in force, logged where it changes: the arms (leaders in
    the video's colour) and the command node 0 joined to the leaders."""
    n_arms = run.scenario.arms.count
    layout = graph_layout(n_arms)
    ids = [str(i + 1) for i in range(n_arms)] + ["0"]
    positions = [layout[i] for i in range(n_arms)] + [layout["command"]]
    positions = [(100 * x, -100 * y) for x, y in positions]  # the graph view's y points down
    leader = np.round(255 * np.asarray(LEADER_RGBA[:3])).astype(np.uint8)
    path = f"{prefix}graph/communication"
    for t, edges, leaders in _graph_states(run, schedule):
        rec.set_time(TIMELINE, duration=t)
        colours = [leader if leaders[i] else (220, 220, 220) for i in range(n_arms)]
        links = [(str(a + 1), str(b + 1)) for a, b in edges]
        links += [("0", str(i + 1)) for i in np.flatnonzero(leaders)]
        rec.log(
            path,
            rr.GraphNodes(ids, positions=positions, colors=[*colours, (255, 200, 0)], labels=ids),
            rr.GraphEdges(links),
        )
    rec.reset_time()


def _log_fault_events(
    rec: rr.RecordingStream, rr: Any, run: RunData, schedule: Schedule, prefix: str
) -> None:
    """A text line where each fault window opens and closes and where the topology
    switches."""
    s = run.scenario
    events: list[tuple[float, str]] = []
    for w in fault_windows(s):
        events.append((w.start_s, f"{w.label}: from {w.start_s:g} s to {w.end_s:g} s"))
        if w.end_s < s.duration:
            events.append((w.end_s, f"{w.label}: over"))
    for k, t in enumerate(schedule.times_s[1:], start=2):
        events.append((t, f"topology {k} in force"))
    for t, text in sorted(events):
        rec.set_time(TIMELINE, duration=t)
        rec.log(f"{prefix}faults/events", rr.TextLog(text, level="WARN"))
    rec.reset_time()


# -------------------------------------------------------------------------------- blueprints


def run_views(rrb: Any, run: RunData, found: list[Signal], prefix: str = "") -> Any:
    """The layout of one run: the 3-D scene beside the communication graph and the fault
    log, then the plots in ``report.md``'s order."""
    origin = f"/{prefix}".rstrip("/")
    scene = rrb.Spatial3DView(
        origin=f"{origin}/scene", name=f"{run.name}: arms, payload trace, desired path"
    )
    side = rrb.Vertical(
        rrb.GraphView(origin=f"{origin}/graph", name="communication graph in force"),
        rrb.TextLogView(origin=f"{origin}/faults", name="faults and topology switches"),
    )
    plots = [
        rrb.TimeSeriesView(origin=f"{origin}/signals/{sig.key}", name=sig.title) for sig in found
    ]
    return rrb.Vertical(
        rrb.Horizontal(scene, side, column_shares=[3, 1]), rrb.Grid(*plots), row_shares=[3, 2]
    )


def _recording(rr: Any, name: str) -> tuple[Any, Any]:
    """A recording stream held in memory (written out whole, atomically, at the end)."""
    rec = rr.RecordingStream(APPLICATION_ID, send_properties=False)
    memory = rec.memory_recording()
    rec.send_recording_name(name)
    return rec, memory


def _save(rec: Any, memory: Any, path: Path) -> Path:
    rec.flush()
    data = memory.drain_as_bytes()
    outputs._atomic(path, lambda handle: handle.write(data))  # whole or not at all
    return path


def write_run_recording(
    path: str | os.PathLike, run: RunData, scene: Scene, schedule: Schedule
) -> Path:
    """Write one run's recording (:func:`log_run`) with its blueprint (:func:`run_views`)
    to ``path``, normally ``RUN_DIR/run.rrd``."""
    rr = import_rerun()
    import rerun.blueprint as rrb

    rec, memory = _recording(rr, run.name)
    found = log_run(rec, run, scene, schedule)
    rec.send_blueprint(rrb.Blueprint(run_views(rrb, run, found), collapse_panels=False))
    return _save(rec, memory, Path(path))


def write_sweep_recording(
    path: str | os.PathLike,
    name: str,
    runs: list[tuple[RunData, Scene, Schedule]],
    table: list[dict[str, Any]],
) -> Path:
    """One recording of a sweep: each kept run under ``runs/<id>/`` (as :func:`log_run`),
    and ``table`` (one dict of scalar metrics per run, ``id`` first) as ``sweep/metrics``
    on the ``run`` sequence, shown as a table. A tab per kept run."""
    rr = import_rerun()
    import rerun.blueprint as rrb

    rec, memory = _recording(rr, name)
    tabs = []
    for run, scene, schedule in runs:
        prefix = f"runs/{run.name}/"
        found = log_run(rec, run, scene, schedule, prefix)
        tabs.append(rrb.Vertical(run_views(rrb, run, found, prefix), name=run.name))
    _log_table(rec, rr, table)
    table_view = rrb.DataframeView(origin="/sweep/metrics", name=f"{name}: metrics per run")
    blueprint = rrb.Blueprint(rrb.Tabs(table_view, *tabs), collapse_panels=False)
    rec.send_blueprint(blueprint)
    return _save(rec, memory, Path(path))


def _log_table(rec: rr.RecordingStream, rr: Any, table: list[dict[str, Any]]) -> None:
    """``table``'s rows on the ``run`` sequence (row k at k), one column per key; a key a
    row lacks is NaN there (numbers) or empty (text)."""
    if not table:
        return
    keys = list(dict.fromkeys(k for row in table for k in row))
    columns: dict[str, Any] = {}
    for key in keys:
        values = [row.get(key) for row in table]
        if all(
            v is None or (isinstance(v, int | float) and not isinstance(v, bool)) for v in values
        ):
            columns[key] = np.array([np.nan if v is None else v for v in values], np.float64)
        else:
            columns[key] = ["" if v is None else str(v) for v in values]
    index = [rr.TimeColumn("run", sequence=np.arange(len(table)))]
    rec.send_columns("sweep/metrics", indexes=index, columns=rr.AnyValues.columns(**columns))
