"""What the video's frames show: a rollout's recorded states at the frame times.

Nothing is simulated again. Frame k shows the recorded row nearest ``t = k / fps``: the arms
at their recorded joints; the payload at its recorded pose (physics mode) or moved rigidly by
the arms' mean flange displacement (kinematic mode, where the payload is not simulated).
Also here are the colours that the video, the figures and the Rerun recording all draw the
desired path, the payload's trace and the leaders in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from iiwa_coop.comms.faults import fault_windows
from iiwa_coop.results.metrics import payload_world_pose, rotation_matrices
from iiwa_coop.results.rollout import Rollout
from iiwa_coop.world.scene import Scene

DESIRED_RGBA = np.array([1.0, 1.0, 1.0, 0.9], np.float32)
TRACE_RGBA = np.array([1.0, 0.85, 0.1, 1.0], np.float32)
LEADER_RGBA = np.array([0.9, 0.1, 0.9, 1.0], np.float32)
MAX_PATH_SEGMENTS = 400  # per drawn polyline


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
    """The rollout's per-frame arrays at ``fps`` frames per second."""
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
