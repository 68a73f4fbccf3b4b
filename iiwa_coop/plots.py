"""Figures of a run, after the paper's Fig. 2, and its communication graphs (Fig. 1, Fig. 4).

Every time plot marks the topology switches with dotted vertical lines and shades the
windows of the scenario's faults. Long runs are
decimated for drawing with a min/max envelope (each bin keeps its lowest and its highest
sample, in time order), so no spike is hidden. Arms are labelled 1-based, as in the paper.
Figures are drawn on bare matplotlib ``Figure`` objects (Agg through ``savefig``): no pyplot
state, no display needed.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import matplotlib
import networkx as nx
import numpy as np
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from iiwa_coop.faults import FaultWindow, fault_windows
from iiwa_coop.metrics import displacement, stretch, tracking_error
from iiwa_coop.rollout import Rollout
from iiwa_coop.topology import Schedule

MAX_POINTS = 2000  # drawn points per line
DPI = 110
LEGEND_MAX_ARMS = 12  # beyond this, a colour bar replaces the legend
BOUND_STYLE = {"color": "red", "linestyle": "--", "linewidth": 1.0}
SWITCH_STYLE = {"color": "black", "linestyle": ":", "linewidth": 1.2}
DESIRED_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.2}


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS):
    """Decimate ``y`` (T, ...) over time to at most ``max_points`` rows per line.

    Returns (x, v), both (P, K) with K the product of y's trailing axes: each of P/2 bins
    keeps its minimum and its maximum sample, at their own times, in time order. Short
    series come back whole."""
    y2 = np.asarray(y, float).reshape(len(t), -1)
    if len(t) <= max_points:
        return np.broadcast_to(np.asarray(t, float)[:, None], y2.shape), y2
    n_bins = max_points // 2
    size = -(-len(t) // n_bins)
    n_bins = -(-len(t) // size)
    padded = np.concatenate([y2, np.repeat(y2[-1:], n_bins * size - len(t), axis=0)])
    blocks = padded.reshape(n_bins, size, -1)
    start = (np.arange(n_bins) * size)[:, None]
    lo = np.minimum(start + blocks.argmin(axis=1), len(t) - 1)
    hi = np.minimum(start + blocks.argmax(axis=1), len(t) - 1)
    idx = np.stack([np.minimum(lo, hi), np.maximum(lo, hi)], axis=1).reshape(2 * n_bins, -1)
    return np.asarray(t, float)[idx], np.take_along_axis(y2, idx, axis=0)


def arm_colours(n_arms: int) -> np.ndarray:
    """(N, 4) one colour per arm: tab10 up to 10 arms, else viridis."""
    cmap = matplotlib.colormaps["tab10" if n_arms <= 10 else "viridis"]
    return cmap(np.arange(n_arms) if n_arms <= 10 else np.linspace(0, 1, n_arms))


def switch_times_s(rollout: Rollout) -> np.ndarray:
    """Times at which the topology in force changed: from the recorded index, else from
    the scenario's schedule (within the recorded span)."""
    series = rollout.series
    t = series["t"]
    if "topology_index" in series:
        index = series["topology_index"]
        return t[1:][np.diff(index) != 0]
    times = np.array([sw.at for sw in rollout.scenario.topology.switches], float)
    return times[(times > t[0]) & (times <= t[-1])]


def _mark_switches(ax: Axes, switches: np.ndarray) -> None:
    for k, t_s in enumerate(switches):
        ax.axvline(t_s, **SWITCH_STYLE, label="topology switch" if k == 0 else None)


def _mark_faults(ax: Axes, windows: list[FaultWindow]) -> None:
    """Shade each fault's time window, one colour per fault, labelled in the legend."""
    cmap = matplotlib.colormaps["Set2"]
    for k, window in enumerate(windows):
        ax.axvspan(window.start_s, window.end_s, color=cmap(k % 8), alpha=0.18, label=window.label)


def _arm_lines(
    ax: Axes,
    t: np.ndarray,
    y: np.ndarray,
    colours: np.ndarray,
    log: bool = False,
    linewidth: float = 1.0,
) -> None:
    """Plot y (T, N, ...) with one colour per arm (axis 1), every trailing line alike."""
    x, v = envelope(t, y)
    per_arm = int(np.prod(y.shape[2:], dtype=int))
    for arm in range(y.shape[1]):
        cols = slice(arm * per_arm, (arm + 1) * per_arm)
        ax.plot(x[:, cols], v[:, cols], color=colours[arm], linewidth=linewidth)
    if log:
        ax.set_yscale("log")


def _arm_key(fig: Figure, axes: list[Axes], colours: np.ndarray) -> None:
    """A legend 'arm 1..N' (small N) or a colour bar over arm ids (large N)."""
    n = len(colours)
    if n <= LEGEND_MAX_ARMS:
        handles = [Line2D([], [], color=c, label=f"arm {i + 1}") for i, c in enumerate(colours)]
        extra, labels = axes[0].get_legend_handles_labels()
        fig.legend(
            handles + extra,
            [h.get_label() for h in handles] + labels,
            loc="outside right center",
            fontsize="small",
        )
        return
    mappable = ScalarMappable(cmap="viridis", norm=Normalize(1, n))
    fig.colorbar(mappable, ax=axes, label="arm")


def _time_figure(
    rollout: Rollout,
    title: str,
    panels: list[tuple[str, Callable[[Axes], None]]],
) -> Figure:
    """One figure of stacked time panels sharing the time axis, switches marked."""
    fig = Figure(figsize=(9, max(4.0, 2.6 * len(panels) + 1.0)), layout="constrained")
    axes = fig.subplots(len(panels), 1, sharex=True)
    axes = list(np.atleast_1d(axes))
    switches = switch_times_s(rollout)
    windows = fault_windows(rollout.scenario)
    for ax, (ylabel, draw) in zip(axes, panels, strict=True):
        draw(ax)
        _mark_switches(ax, switches)
        _mark_faults(ax, windows)
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time t (s)")
    s = rollout.scenario
    fig.suptitle(f"{title}\n{s.name}, {s.mode} mode, {s.controller.method}", fontsize="medium")
    _arm_key(fig, axes, arm_colours(s.arms.count))
    return fig


def _bounds(ax: Axes, lo: float, hi: float, unit: str) -> None:
    ax.axhline(lo, **BOUND_STYLE, label=f"bounds [{lo:g}, {hi:g}] {unit}")
    ax.axhline(hi, **BOUND_STYLE)


def _arm1_path(rollout: Rollout) -> Figure:
    """Fig. 2(a): arm 1's flange path and the desired path through its start, world frame."""
    series = rollout.series
    ee = series["ee_pos"][:, 0]
    desired = ee[0] + series["r_d"]
    stride = max(1, -(-len(ee) // MAX_POINTS))
    fig = Figure(figsize=(7, 6), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    ax.plot(*desired[::stride].T, **DESIRED_STYLE, label="desired r_1(0) + r_d(t)")
    ax.plot(*ee[::stride].T, color="tab:blue", linewidth=1.5, label="arm 1 flange r_1(t)")
    ax.scatter(*ee[0], color="tab:green", marker="o", label="start")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_aspect("equal")  # metres alike on all axes: z detail is in "displacement"
    s = rollout.scenario
    ax.set_title(f"arm 1 path, world frame\n{s.name}, {s.mode} mode", fontsize="medium")
    ax.legend(loc="upper left", fontsize="small")
    return fig


def _figure_builders(rollout: Rollout) -> dict[str, Callable[[], Figure]]:
    """Name -> builder for every figure this rollout has the series for."""
    s, series = rollout.scenario, rollout.series
    t = series["t"]
    colours = arm_colours(s.arms.count)
    n_joints = series["q"].shape[2]

    def lines(y, log=False, extra=None):
        def draw(ax):
            _arm_lines(ax, t, y, colours, log=log)
            if extra is not None:
                extra(ax)

        return draw

    builders: dict[str, Callable[[], Figure]] = {
        "arm1_path": lambda: _arm1_path(rollout),
        "joint_angles": lambda: _time_figure(
            rollout,
            f"joint angles theta (all {n_joints} joints of every arm)",
            [
                (
                    "theta (rad)",
                    lines(series["q"], extra=lambda ax: _bounds(ax, *s.arms.joint_limits, "rad")),
                )
            ],
        ),
        "joint_speeds": lambda: _time_figure(
            rollout, "joint speeds (all joints of every arm)", _speed_panels(rollout, lines)
        ),
        "position_error": lambda: _time_figure(
            rollout,
            "position error |d_i(t) - d_0(t)|, d_i = r_i(t) - r_i(0), d_0 = r_d(t) - r_d(0)",
            [("error (m)", lines(tracking_error(series), log=True))],
        ),
        "displacement": lambda: _time_figure(
            rollout,
            "r_i(t) - r_i(0) per axis (dashed: desired r_d(t) - r_d(0))",
            [
                (f"{axis} (m)", _displacement_panel(t, series, k, colours))
                for k, axis in enumerate("xyz")
            ],
        ),
    }
    if "lam" in series:
        builders["lambda"] = lambda: _time_figure(
            rollout,
            "RNN costate lambda (16), per task axis",
            [(f"lambda_{axis}", lines(series["lam"][:, :, k])) for k, axis in enumerate("xyz")],
        )
    if "vhat" in series:
        observer_error = np.linalg.norm(series["vhat"] - series["v_d"][:, None, :], axis=-1)
        builders["observer_error"] = lambda: _time_figure(
            rollout,
            "observer error |vhat_i(t) - v_d(t)|",
            [("error (m/s)", lines(observer_error, log=True))],
        )
    if "equality_residual" in series:
        builders["equality_residual"] = lambda: _time_figure(
            rollout,
            "equality residual |J_i x_i - vhat_i + k e_i|",
            [("residual (m/s)", lines(series["equality_residual"], log=True))],
        )
    if "weld_force" in series:
        builders["payload_stretch"] = lambda: _time_figure(
            rollout,
            "payload stretch: largest change of a flange-to-flange distance",
            [("stretch (m)", lambda ax: _single_line(ax, t, stretch(series)))],
        )
        builders["weld_force"] = lambda: _time_figure(
            rollout,
            "grasp weld force (translational constraint force per weld)",
            [("force (N)", lines(series["weld_force"]))],
        )
    return builders


def _speed_panels(rollout: Rollout, lines) -> list[tuple[str, Callable[[Axes], None]]]:
    s, series = rollout.scenario, rollout.series

    def with_bounds(ax):
        _bounds(ax, *s.arms.velocity_limits, "rad/s")

    panels = [("commanded x (rad/s)", lines(series["joint_vel_cmd"], extra=with_bounds))]
    if "qvel" in series:
        panels.append(("measured (rad/s)", lines(series["qvel"], extra=with_bounds)))
    return panels


def _displacement_panel(t, series, axis: int, colours) -> Callable[[Axes], None]:
    def draw(ax):
        _arm_lines(ax, t, displacement(series)[:, :, axis], colours)
        x, v = envelope(t, series["r_d"][:, axis])
        ax.plot(x[:, 0], v[:, 0], **DESIRED_STYLE, label="desired")

    return draw


def _single_line(ax: Axes, t: np.ndarray, y: np.ndarray) -> None:
    x, v = envelope(t, y)
    ax.plot(x[:, 0], v[:, 0], color="tab:purple", linewidth=1.2)


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    return path


def make_figures(rollout: Rollout, folder: str | os.PathLike) -> dict[str, Path]:
    """Write every figure the rollout has data for as ``folder/<name>.png``; returns
    name -> path. Names: arm1_path, joint_angles, joint_speeds, position_error,
    displacement, and where recorded lambda, observer_error, equality_residual,
    payload_stretch, weld_force. Nothing is drawn for a rollout with no rows."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if not len(rollout.series.get("t", ())):
        return {}
    return {
        name: _save(build(), folder / f"{name}.png")
        for name, build in _figure_builders(rollout).items()
    }


def _graph_layout(n_arms: int) -> dict[int | str, tuple[float, float]]:
    """Arms on a circle, counter-clockwise from the right (as placed in the scene); the
    command node outside it, top left, so that no edge runs through it."""
    angle = 2 * np.pi * np.arange(n_arms) / n_arms
    pos: dict[int | str, tuple[float, float]] = {
        i: (float(np.cos(a)), float(np.sin(a))) for i, a in enumerate(angle)
    }
    pos["command"] = (-1.45, 1.45)
    return pos


def draw_topology(ax: Axes, n_arms: int, edges, leaders: np.ndarray) -> int:
    """Draw one graph: arms 1..N as nodes (leaders filled), the command node 0 as a star,
    leaders joined to it by dashed lines. Returns the number of arm nodes drawn."""
    graph = nx.Graph()
    graph.add_nodes_from(range(n_arms))
    graph.add_edges_from(edges)
    pos = _graph_layout(n_arms)
    leader_ids = [int(i) for i in np.flatnonzero(leaders)]
    nx.draw_networkx_edges(graph, pos, ax=ax, width=1.5, edge_color="0.3")
    for i in leader_ids:
        (x0, y0), (x1, y1) = pos["command"], pos[i]
        ax.plot([x0, x1], [y0, y1], color="tab:red", linestyle="--", linewidth=1.2)
    colours = ["tab:red" if leaders[i] else "white" for i in range(n_arms)]
    nodes = nx.draw_networkx_nodes(
        graph, pos, ax=ax, node_color=colours, edgecolors="black", node_size=520
    )
    nx.draw_networkx_labels(graph, pos, {i: str(i + 1) for i in range(n_arms)}, ax=ax)
    ax.scatter(*pos["command"], marker="*", s=600, color="gold", edgecolors="black", zorder=3)
    ax.annotate("0", pos["command"], xytext=(8, 8), textcoords="offset points")
    ax.set_xlim(-1.75, 1.3)
    ax.set_ylim(-1.3, 1.75)
    ax.set_aspect("equal")
    ax.axis("off")
    return len(nodes.get_offsets())


def graph_figures(schedule: Schedule, folder: str | os.PathLike) -> list[tuple[Path, int]]:
    """One picture per topology of the schedule, ``folder/topology_<k>.png`` (k from 1).
    Returns (path, number of arm nodes drawn) for each."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    ends = [*schedule.times_s[1:], None]
    for k, (topo, start, end) in enumerate(
        zip(schedule.topologies, schedule.times_s, ends, strict=True), start=1
    ):
        fig = Figure(figsize=(5.2, 5.6), layout="constrained")
        ax = fig.subplots()
        n_drawn = draw_topology(ax, topo.n_arms, topo.edges, topo.leaders)
        leaders = ", ".join(str(i + 1) for i in np.flatnonzero(topo.leaders))
        span = f"{start:g} s <= t < {end:g} s" if end is not None else f"t >= {start:g} s"
        ax.set_title(
            f"topology {k}: {span}\nleaders {leaders} (dashed: hear the command, star 0)",
            fontsize="medium",
        )
        out.append((_save(fig, folder / f"topology_{k}.png"), n_drawn))
    return out
