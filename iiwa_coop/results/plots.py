"""Figures of a run, after the paper's Fig. 2, and its communication graphs (Fig. 1, Fig. 4).

Every figure is drawn under the package's style file (``styles/iiwa_coop.mplstyle``) and
written as a 150 dpi PNG, plus a PDF or SVG copy when ``output.figure_format`` asks. Every
time plot marks the topology switches with dotted vertical lines and shades the windows of
the scenario's faults. Lengths are shown in the SI unit that suits their size (m, mm, um),
so no axis carries offset text. Log panels start at the data's floor (the 1st percentile of
the positive samples, a decade down), so a single exact zero at t = 0 cannot stretch them.
Long runs are decimated for drawing with a min/max envelope (each bin keeps its lowest and
its highest sample, in time order), so no spike is hidden. Arms and joints are 1-based, as
in the paper. Figures are bare matplotlib ``Figure`` objects (Agg through ``savefig``): no
pyplot state, no display needed.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.style
import networkx as nx
import numpy as np
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.collections import PathCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from iiwa_coop.comms.faults import FaultWindow, fault_windows
from iiwa_coop.comms.topology import Schedule
from iiwa_coop.results.metrics import (
    displacement,
    flange_targets,
    orientation_error,
    tracking_error,
)
from iiwa_coop.results.overlay import path_plane_axes
from iiwa_coop.results.replay import LEADER_RGBA
from iiwa_coop.results.rollout import Rollout

STYLE_PATH = Path(__file__).parents[1] / "styles" / "iiwa_coop.mplstyle"
PNG_DPI = 150
MAX_POINTS = 2000  # drawn points per line
LEGEND_MAX_ARMS = 12  # beyond this, a colour bar replaces the per-arm legend
FIG_WIDTH_IN = 8.0
PANEL_HEIGHT_IN = 2.3
ARM_LINE: dict[str, Any] = {"linewidth": 0.8, "alpha": 0.85}
JOINT_LINE: dict[str, Any] = {"linewidth": 0.6, "alpha": 0.75}  # one line per arm and joint
BOUND_STYLE: dict[str, Any] = {"color": "0.25", "linestyle": "--", "linewidth": 1.0, "zorder": 4}
SWITCH_STYLE: dict[str, Any] = {"color": "black", "linestyle": ":", "linewidth": 1.2}
DESIRED_STYLE: dict[str, Any] = {
    "color": "black",
    "linestyle": (0, (4, 2)),
    "linewidth": 1.6,
    "zorder": 5,
}
BOUND_HIT_TOL = 1e-3  # a joint within this of a bound (rad, rad/s) has reached it
MAX_HIT_LABELS = 4  # bound hits named on the panel; the rest are counted
HIT_LABEL_WIDTH = 0.15  # of the axes' width, per named bound hit
LOG_FLOOR_PERCENTILE = 1.0
FEW_LEGEND_ENTRIES = 3  # up to this many, the legend sits below the panels in one row
MAX_LISTED_IDS = 12  # arm ids written out in a title
FAULT_LABEL_PREFIX = "faults["  # fault windows' labels (faults.fault_label)
FAULT_HATCHES = ("/", "\\", ".", "|", "-", "x", "+", "o")  # one per fault window (sparse)
NOISE_BINS = 250  # noisy error signals are drawn as their maximum per bin of time
LEADER_COLOUR = tuple(float(c) for c in LEADER_RGBA[:3])  # as in the video
# (scale, name): the first whose scale is <= the largest magnitude is used
Units = tuple[tuple[float, str], ...]
LENGTH_UNITS: Units = ((1.0, "m"), (1e-3, "mm"), (1e-6, "µm"), (1e-9, "nm"))
SPEED_UNITS: Units = ((1.0, "m/s"), (1e-3, "mm/s"), (1e-6, "µm/s"), (1e-9, "nm/s"))


@contextmanager
def figure_style() -> Iterator[None]:
    """The package's matplotlib style, for drawing and saving a figure."""
    with matplotlib.style.context(STYLE_PATH):
        yield


def envelope(
    t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS
) -> tuple[np.ndarray, np.ndarray]:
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


def unit_for(values: np.ndarray, units: Units = LENGTH_UNITS) -> tuple[float, str]:
    """(scale, name) of the largest unit in which ``max |values|`` is at least 1."""
    peak = float(np.nanmax(np.abs(values))) if np.size(values) else 0.0
    if not np.isfinite(peak) or peak == 0.0:
        return units[0]
    return next(((s, name) for s, name in units if peak >= s), units[-1])


def log_floor(values: np.ndarray) -> float | None:
    """The bottom of a log axis for ``values``: their positive samples' 1st percentile,
    rounded down to a decade (None if none is positive)."""
    positive = np.asarray(values, float)
    positive = positive[np.isfinite(positive) & (positive > 0)]
    if not positive.size:
        return None
    return float(10.0 ** np.floor(np.log10(np.percentile(positive, LOG_FLOOR_PERCENTILE))))


def set_log_scale(ax: Axes, values: np.ndarray) -> None:
    """Log y axis from the data's floor; over more than a decade only decades are labelled."""
    ax.set_yscale("log")
    floor = log_floor(values)
    if floor is None:
        return
    ax.set_ylim(bottom=floor)
    if np.nanmax(values) >= 10.0 * floor:
        ax.yaxis.set_minor_formatter(NullFormatter())


def arm_colours(n_arms: int) -> np.ndarray:
    """(N, 4) one colour per arm: tab10 up to 10 arms, else viridis."""
    cmap = matplotlib.colormaps["tab10" if n_arms <= 10 else "viridis"]
    return cmap(np.arange(n_arms) if n_arms <= 10 else np.linspace(0, 1, n_arms))


def joint_colours(n_joints: int) -> np.ndarray:
    """(7, 4) one colour per joint (Dark2: seven distinct hues)."""
    return matplotlib.colormaps["Dark2"](np.arange(n_joints) % 8)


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
    """Shade each fault's time window, one colour and one hatch pattern per fault (so that
    windows that overlap, or one that spans the whole run, still tell apart), labelled in
    the legend."""
    cmap = matplotlib.colormaps["Dark2"]
    for k, window in enumerate(windows):
        colour = cmap(k % 8)
        ax.axvspan(
            window.start_s, window.end_s, facecolor=(*colour[:3], 0.07),
            edgecolor=(*colour[:3], 0.3), hatch=FAULT_HATCHES[k % len(FAULT_HATCHES)],
            linewidth=0.0, label=window.label,
        )  # fmt: skip


def _arm_label(arm: int, n_arms: int) -> str:
    """Legend label of an arm's lines; hidden (leading _) when a colour bar stands in."""
    return f"arm {arm + 1}" if n_arms <= LEGEND_MAX_ARMS else f"_arm {arm + 1}"


def _arm_lines(ax: Axes, t: np.ndarray, y: np.ndarray, scale: float = 1.0) -> None:
    """Plot y (T, N) / scale with one colour per arm, labelled 'arm i'."""
    n = y.shape[1]
    colours = arm_colours(n)
    x, v = envelope(t, y)
    for arm in range(n):
        ax.plot(x[:, arm], v[:, arm] / scale, color=colours[arm], **ARM_LINE)
        ax.lines[-1].set_label(_arm_label(arm, n))


def _figure_legend(fig: Figure, axes: list[Axes], n_arms: int | None) -> None:
    """The figure's legend: every labelled curve once, in drawing order, beside the panels
    (below them for a few entries); the fault windows in a second legend below; for many
    arms (n_arms > LEGEND_MAX_ARMS) a colour bar over the arm ids as well."""
    seen: dict[str, object] = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(label, handle)
    faults = {label: h for label, h in seen.items() if label.startswith(FAULT_LABEL_PREFIX)}
    curves = {label: h for label, h in seen.items() if label not in faults}
    if len(curves) <= FEW_LEGEND_ENTRIES:  # one legend below the panels
        ncols = 2 if faults else max(1, len(curves))
        if seen:
            _legend(fig, {**curves, **faults}, "outside lower center", ncols)
    else:  # the curves beside the panels, the fault windows below them
        _legend(fig, curves, "outside right upper", 1)
        if faults:
            _legend(fig, faults, "outside lower center", 2)
    if n_arms is not None and n_arms > LEGEND_MAX_ARMS:
        mappable = ScalarMappable(cmap="viridis", norm=Normalize(1, n_arms))
        fig.colorbar(mappable, ax=axes, label="arm", location="right")


def _legend(fig: Figure, entries: dict[str, object], loc: str, ncols: int) -> None:
    legend = fig.legend(list(entries.values()), list(entries), loc=loc, ncols=ncols)  # type: ignore[call-overload]
    for line in legend.get_lines():  # the legend's own copies: thick enough to read
        line.set_linewidth(max(2.0, line.get_linewidth()))
        line.set_alpha(1.0)
    for handle in legend.legend_handles:  # a marker of many colours: drawn neutral
        if isinstance(handle, PathCollection):
            handle.set_edgecolor("black")
    for patch in legend.get_patches():  # a fault's swatch: its hatch dense and dark enough
        if patch.get_hatch():
            patch.set_edgecolor((*patch.get_edgecolor()[:3], 0.9))
            patch.set_hatch(3 * patch.get_hatch())


def _suptitle(fig: Figure, rollout: Rollout, title: str) -> None:
    s = rollout.scenario
    fig.suptitle(f"{title}\n{s.name}, {s.mode} mode, {s.controller.method}")


Panel = tuple[str, Callable[[Axes], None]]  # (y label with unit, draw)


def _time_figure(rollout: Rollout, title: str, panels: list[Panel], arm_key: bool = True) -> Figure:
    """Stacked time panels sharing the time axis, switches and faults marked, one legend."""
    height = max(3.6, PANEL_HEIGHT_IN * len(panels) + 1.3)
    fig = Figure(figsize=(FIG_WIDTH_IN, height), layout="constrained")
    axes = list(np.atleast_1d(fig.subplots(len(panels), 1, sharex=True)))
    _decorate_time_axes(rollout, axes, panels)
    _suptitle(fig, rollout, title)
    _figure_legend(fig, axes, rollout.scenario.arms.count if arm_key else None)
    return fig


def _decorate_time_axes(rollout: Rollout, axes: list[Axes], panels: list[Panel]) -> None:
    switches = switch_times_s(rollout)
    windows = fault_windows(rollout.scenario)
    t = rollout.series["t"]
    for ax, (ylabel, draw) in zip(axes, panels, strict=True):
        draw(ax)
        _mark_switches(ax, switches)
        _mark_faults(ax, windows)
        ax.set_ylabel(ylabel)
        ax.set_xlim(t[0], t[-1])
    axes[-1].set_xlabel("time t (s)")


# ------------------------------------------------------------------------- joints and bounds


BoundHit = tuple[int, int, float, float]  # (arm, joint, first time s, bound), 0-based


def bound_hits(
    t: np.ndarray, y: np.ndarray, lo: float, hi: float, tol: float = BOUND_HIT_TOL
) -> list[BoundHit]:
    """(arm, joint, first time s, bound) for every arm and joint of y (T, N, 7) that comes
    within ``tol`` of a bound, ordered by that time (0-based arm and joint)."""
    at_hi, at_lo = y >= hi - tol, y <= lo + tol
    hits = []
    for arm, joint in zip(*np.nonzero((at_hi | at_lo).any(axis=0)), strict=True):
        row = int(np.argmax(at_hi[:, arm, joint] | at_lo[:, arm, joint]))
        bound = hi if at_hi[row, arm, joint] else lo
        hits.append((int(arm), int(joint), float(t[row]), bound))
    return sorted(hits, key=lambda hit: hit[2])


def _joint_panel(
    t: np.ndarray, y: np.ndarray, lo: float, hi: float, unit: str
) -> Callable[[Axes], None]:
    """y (T, N, 7): one colour per joint, every arm a thin line; bounds dashed; the first
    time each arm and joint reaches a bound marked, the first few named."""

    def draw(ax: Axes) -> None:
        n_arms, n_joints = y.shape[1:]
        colours = joint_colours(n_joints)
        x, v = envelope(t, y)
        v = v.reshape(len(v), n_arms, n_joints)
        x = x.reshape(len(x), n_arms, n_joints)
        for joint, arm in itertools.product(range(n_joints), range(n_arms)):
            label = f"joint {joint + 1}" if arm == 0 else None
            ax.plot(
                x[:, arm, joint], v[:, arm, joint], color=colours[joint], label=label, **JOINT_LINE
            )
        ax.axhline(lo, **BOUND_STYLE, label=f"bounds {lo:g}, {hi:g} {unit}")
        ax.axhline(hi, **BOUND_STYLE)
        _mark_bound_hits(ax, bound_hits(t, y, lo, hi), colours)
        margin = 0.08 * (hi - lo)
        ax.set_ylim(min(lo, float(y.min())) - margin, max(hi, float(y.max())) + margin)

    return draw


def _mark_bound_hits(ax: Axes, hits: list[BoundHit], colours: np.ndarray) -> None:
    if not hits:
        return
    times = [h[2] for h in hits]
    values = [h[3] for h in hits]
    ax.scatter(
        times,
        values,
        s=36,
        facecolors="none",
        edgecolors=[colours[h[1]] for h in hits],
        linewidths=1.5,
        zorder=6,
        label="bound reached (first time)",
    )
    _name_bound_hits(ax, hits[:MAX_HIT_LABELS], colours)
    if len(hits) > MAX_HIT_LABELS:
        note = f"{len(hits)} arm-joints reach a bound; the first {MAX_HIT_LABELS} are named"
        ax.set_title(note, loc="right", fontsize=9)


def _name_bound_hits(ax: Axes, hits: list[BoundHit], colours: np.ndarray) -> None:
    """Label each hit 'arm i jk' in a row just inside its bound, spread along time so that
    no two labels overlap, with an arrow to its marker."""
    lines = [line for line in ax.lines if np.size(line.get_xdata()) > 2]
    t_all = np.concatenate([line.get_xdata() for line in lines]) if lines else np.zeros(1)
    t0, t1 = float(t_all.min()), float(t_all.max())
    span = max(t1 - t0, 1e-9)
    last_x = {True: -np.inf, False: -np.inf}  # per bound side: the previous label's start
    for arm, joint, t_s, bound in hits:
        upper = bound > 0
        x = min(max((t_s - t0) / span, last_x[upper] + HIT_LABEL_WIDTH), 1.0 - HIT_LABEL_WIDTH)
        last_x[upper] = x
        ax.annotate(
            f"arm {arm + 1} j{joint + 1}",
            (t_s, bound),
            xytext=(x, 0.80 if upper else 0.20),
            textcoords="axes fraction",
            fontsize=9,
            color=colours[joint],
            va="center",
            bbox={"facecolor": "white", "alpha": 0.8, "linewidth": 0, "pad": 1.0},
            arrowprops={"arrowstyle": "-", "color": colours[joint], "linewidth": 0.8},
            zorder=7,
        )


def _joint_figure(rollout: Rollout, title: str, panels: list[Panel]) -> Figure:
    return _time_figure(rollout, title, panels, arm_key=False)


def _joint_angles(rollout: Rollout) -> Figure:
    s, series = rollout.scenario, rollout.series
    lo, hi = s.arms.joint_limits
    panel = (r"$\theta$ (rad)", _joint_panel(series["t"], series["q"], lo, hi, "rad"))
    return _joint_figure(rollout, r"joint angles $\theta_i(t)$, every arm (Fig. 2b)", [panel])


def _joint_speeds(rollout: Rollout) -> Figure:
    s, series = rollout.scenario, rollout.series
    lo, hi = s.arms.velocity_limits
    t = series["t"]
    panels = [
        (
            r"commanded $\dot\theta$ (rad/s)",
            _joint_panel(t, series["joint_vel_cmd"], lo, hi, "rad/s"),
        )
    ]
    if "qvel" in series:
        panels.append(
            (r"measured $\dot\theta$ (rad/s)", _joint_panel(t, series["qvel"], lo, hi, "rad/s"))
        )
    return _joint_figure(rollout, r"joint speeds $\dot\theta_i(t)$, every arm (Fig. 2c)", panels)


# ------------------------------------------------------------------------- paths and errors


def _arm1_path(rollout: Rollout) -> Figure:
    """Fig. 2(a): arm 1's flange displacement d_1 = r_1(t) - r_1(0) against the desired
    d_0 = r_d(t) - r_d(0): in the plane the path moves in (equal aspect), and along the
    third axis over time."""
    series = rollout.series
    t, d1, d0 = series["t"], displacement(series)[:, 0], series["r_d"]
    a, b, c = path_plane_axes(d0)
    names = "xyz"
    fig = Figure(figsize=(FIG_WIDTH_IN, 4.4), layout="constrained")
    plane, third = fig.subplots(1, 2, width_ratios=[1.0, 1.15])
    scale, unit = unit_for(np.concatenate([d1[:, [a, b]], d0[:, [a, b]]]))
    stride = max(1, -(-len(t) // MAX_POINTS))
    plane.plot(
        d1[::stride, a] / scale,
        d1[::stride, b] / scale,
        color="tab:blue",
        linewidth=4.0,
        alpha=0.55,
        label=r"arm 1 flange $d_1(t)$",
    )
    plane.plot(
        d0[::stride, a] / scale, d0[::stride, b] / scale, **DESIRED_STYLE, label=r"desired $d_0(t)$"
    )
    plane.plot(0.0, 0.0, "o", color="tab:green", markersize=7, zorder=6, label="start")
    plane.set_aspect("equal", adjustable="datalim")
    plane.set_xlabel(f"{names[a]} displacement ({unit})")
    plane.set_ylabel(f"{names[b]} displacement ({unit})")
    plane.set_title(f"in the {names[a]}{names[b]} plane")
    scale_c, unit_c = unit_for(np.concatenate([d1[:, c], d0[:, c]]))
    x, v = envelope(t, np.stack([d1[:, c], d0[:, c]], axis=1))
    third.plot(x[:, 0], v[:, 0] / scale_c, color="tab:blue", linewidth=1.2)
    third.plot(x[:, 1], v[:, 1] / scale_c, **DESIRED_STYLE)
    third.set_xlim(t[0], t[-1])
    third.set_xlabel("time t (s)")
    third.set_ylabel(f"{names[c]} displacement ({unit_c})")
    third.set_title(f"along {names[c]}")
    _suptitle(fig, rollout, "arm 1 path, displacement from its start (Fig. 2a)")
    _figure_legend(fig, [plane], None)
    return fig


def _displacement(rollout: Rollout) -> Figure:
    """Fig. 2(h)-(j): d_i per axis for every arm, the desired d_0 dashed on top."""
    series = rollout.series
    t, d, d0 = series["t"], displacement(series), series["r_d"]

    def panel(axis: int) -> Panel:
        scale, unit = unit_for(np.concatenate([d[:, :, axis].ravel(), d0[:, axis]]))

        def draw(ax: Axes) -> None:
            _arm_lines(ax, t, d[:, :, axis], scale)
            x, v = envelope(t, d0[:, axis])
            ax.plot(x[:, 0], v[:, 0] / scale, **DESIRED_STYLE, label=r"desired $d_0(t)$")

        return f"{'xyz'[axis]} ({unit})", draw

    return _time_figure(
        rollout,
        r"displacement $d_i(t) = r_i(t) - r_i(0)$ per axis (Fig. 2h-j)",
        [panel(k) for k in range(3)],
    )


def _log_arm_panel(t: np.ndarray, y: np.ndarray) -> Callable[[Axes], None]:
    def draw(ax: Axes) -> None:
        _arm_lines(ax, t, y)
        set_log_scale(ax, y)

    return draw


def _tracking_error(rollout: Rollout) -> Figure:
    series, target = rollout.series, flange_targets(rollout)
    title = (
        r"tracking error $|d_i(t) - d_0(t)|$, every arm (Fig. 2f)"
        if target is None
        else r"tracking error $|d_i(t) - d_0(t) - (R_d(t) - I)\,o_i|$, every arm"
    )
    err = tracking_error(series, target)
    return _time_figure(rollout, title, [("tracking error (m)", _log_arm_panel(series["t"], err))])


def _orientation_error(rollout: Rollout) -> Figure:
    """Each flange's orientation error ``angle(R_i(t), R_d(t) R_i(0))`` and, in physics
    mode, the payload's (rad, log scale)."""
    series = rollout.series
    t = series["t"]
    rot_d = rollout.scenario.trajectory.build().rotation(t)
    panels: list[Panel] = [
        (
            "flange orientation error (rad)",
            _log_arm_panel(t, orientation_error(series["ee_quat"], rot_d)),
        )
    ]
    if "payload_quat" in series:
        payload = orientation_error(series["payload_quat"], rot_d)

        def draw(ax: Axes) -> None:
            x, v = envelope(t, payload)
            ax.plot(x[:, 0], v[:, 0], color="black", linewidth=1.2, label="payload")
            set_log_scale(ax, payload)

        panels.append(("payload orientation error (rad)", draw))
    title = r"orientation error: angle of $R(t)$ from $R_d(t) R(0)$"
    if "payload_quat" in series and rollout.scenario.payload.grasp == "point":
        title += "\npoint welds let the flanges turn freely; the payload holds (below)"
    return _time_figure(rollout, title, panels)


def _angular_velocity(rollout: Rollout) -> Figure:
    """Each arm's estimate of the payload's angular velocity per axis against ``w_d``."""
    series = rollout.series
    t, omega = series["t"], series["omega_hat"]
    w_d = rollout.scenario.trajectory.build().angular_velocity(t)

    def panel(k: int) -> Panel:
        def draw(ax: Axes) -> None:
            _arm_lines(ax, t, omega[:, :, k])
            x, v = envelope(t, w_d[:, k])
            ax.plot(x[:, 0], v[:, 0], **DESIRED_STYLE, label=r"desired $\omega_d(t)$")

        return rf"$\hat\omega_{{i,{'xyz'[k]}}}$ (rad/s)", draw

    return _time_figure(
        rollout,
        r"observer (7) on the twist: angular velocity estimates against $\omega_d$",
        [panel(k) for k in range(3)],
    )


def _observer(rollout: Rollout) -> Figure:
    """Fig. 2(e): each arm's estimate vhat_i against v_d per axis (left), and the observer
    error ``|vhat_i - v_d|`` on a log scale (right: worst and median arm, all arms shaded)."""
    series = rollout.series
    t, vhat, v_d = series["t"], series["vhat"], series["v_d"]
    fig = Figure(figsize=(FIG_WIDTH_IN + 1.5, 6.6), layout="constrained")
    mosaic = fig.subplot_mosaic(
        [["x", "error"], ["y", "error"], ["z", "error"]], width_ratios=[1.2, 1.0]
    )
    panels: list[Panel] = []
    scale, unit = unit_for(np.concatenate([vhat.ravel(), v_d.ravel()]), SPEED_UNITS)
    for k, axis in enumerate("xyz"):

        def draw(ax: Axes, k: int = k) -> None:
            _arm_lines(ax, t, vhat[:, :, k], scale)
            x, v = envelope(t, v_d[:, k])
            ax.plot(x[:, 0], v[:, 0] / scale, **DESIRED_STYLE, label=r"desired $v_d(t)$")
            if not (np.any(vhat[:, :, k]) or np.any(v_d[:, k])):
                _mark_all_zero(ax, f"all zero: nothing moves along {'xyz'[k]}")

        panels.append((rf"$\hat v_{{i,{axis}}}$ ({unit})", draw))
    estimate_axes = [mosaic[a] for a in "xyz"]
    for ax in estimate_axes[:2]:
        ax.sharex(estimate_axes[2])
        ax.tick_params(labelbottom=False)
    _decorate_time_axes(rollout, estimate_axes, panels)
    error = np.linalg.norm(vhat - v_d[:, None, :], axis=-1) / scale
    _error_band(mosaic["error"], t, error)
    _decorate_time_axes(
        rollout,
        [mosaic["error"]],
        [(rf"$|\hat v_i - v_d|$, max per bin ({unit})", lambda ax: None)],
    )
    mosaic["error"].set_title("observer error")
    mosaic["x"].set_title(r"estimates $\hat v_i$ against $v_d$")
    _suptitle(fig, rollout, "velocity observer (7): estimates and error (Fig. 2e)")
    _figure_legend(fig, [*estimate_axes, mosaic["error"]], rollout.scenario.arms.count)
    return fig


def _mark_all_zero(ax: Axes, note: str) -> None:
    """A panel whose every sample is 0: a symmetric unit range (not matplotlib's +-0.04
    around a constant) and a note saying so."""
    ax.set_ylim(-1.0, 1.0)
    ax.text(0.5, 0.62, note, transform=ax.transAxes, ha="center", va="center", color="0.3")


def bin_max(
    t: np.ndarray, y: np.ndarray, n_bins: int = NOISE_BINS
) -> tuple[np.ndarray, np.ndarray]:
    """(t_mid (B,), y_max (B, ...)): the maximum of y (T, ...) over each of B equal runs
    of rows, at the runs' mid times; short series come back whole."""
    if len(t) <= 2 * n_bins:
        return np.asarray(t, float), np.asarray(y, float)
    edges = np.linspace(0, len(t), n_bins + 1).astype(int)
    y_max = np.maximum.reduceat(np.asarray(y, float), edges[:-1], axis=0)
    return 0.5 * (t[edges[:-1]] + t[edges[1:] - 1]), y_max


def _error_band(ax: Axes, t: np.ndarray, error: np.ndarray) -> None:
    """error (T, N) on a log scale, as its maximum per bin of time: the worst arm (black),
    the median arm (grey) and the range over arms shaded; readable for any N."""
    t_mid, per_arm = bin_max(t, error)
    ax.fill_between(
        t_mid,
        per_arm.min(axis=1),
        per_arm.max(axis=1),
        color="0.6",
        alpha=0.35,
        linewidth=0,
        label="range over arms",
    )
    ax.plot(t_mid, np.median(per_arm, axis=1), color="0.35", label="median arm")
    ax.plot(t_mid, per_arm.max(axis=1), color="black", label="worst arm")
    set_log_scale(ax, per_arm)


def _lambda(rollout: Rollout) -> Figure:
    """Fig. 2(d): the RNN's costate. J^T lambda is a joint speed (rad/s) and J maps rad/s
    to m/s, so lambda is in 1/(m s) with radians counted as 1."""
    series = rollout.series
    t, lam = series["t"], series["lam"]

    def panel(k: int) -> Panel:
        return rf"$\lambda_{{i,{'xyz'[k]}}}$ (1/(m s))", lambda ax: _arm_lines(ax, t, lam[:, :, k])

    return _time_figure(
        rollout,
        r"RNN costate $\lambda_i$ (16), per task axis (Fig. 2d)",
        [panel(k) for k in range(3)],
    )


def _equality_residual(rollout: Rollout) -> Figure:
    """Fig. 2(g), per arm; the residual is noise-like, so each arm's line is its maximum
    over bins of time (a spike stays visible, and so does which arm has it)."""
    series = rollout.series
    t_mid, per_arm = bin_max(series["t"], series["equality_residual"])
    bin_ms = 1e3 * (series["t"][-1] - series["t"][0]) / max(1, len(t_mid))
    return _time_figure(
        rollout,
        r"equality residual $|J_i\dot\theta_i - \hat v_i + k e_i|$ (Fig. 2g)",
        [(f"residual, max per {bin_ms:.0f} ms (m/s)", _log_arm_panel(t_mid, per_arm))],
    )


def stretch_with_pair(ee_pos: np.ndarray, chunk: int = 512) -> tuple[np.ndarray, tuple[int, int]]:
    """(T,) the largest change over flange pairs of their distance, and the (0-based) pair
    whose change is largest over the run."""
    d0 = np.linalg.norm(ee_pos[0, :, None] - ee_pos[0, None, :], axis=-1)
    out = np.empty(len(ee_pos))
    worst = np.zeros_like(d0)
    for start in range(0, len(ee_pos), chunk):
        block = ee_pos[start : start + chunk]
        change = np.abs(np.linalg.norm(block[:, :, None] - block[:, None, :], axis=-1) - d0)
        out[start : start + len(block)] = change.max(axis=(1, 2))
        worst = np.maximum(worst, change.max(axis=0))
    i, j = np.unravel_index(np.argmax(worst), worst.shape)
    return out, (int(min(i, j)), int(max(i, j)))


def _payload_stretch(rollout: Rollout) -> Figure:
    series = rollout.series
    t = series["t"]
    stretch, (i, j) = stretch_with_pair(series["ee_pos"])
    scale, unit = unit_for(stretch)

    def draw(ax: Axes) -> None:
        x, v = envelope(t, stretch)
        ax.plot(
            x[:, 0],
            v[:, 0] / scale,
            color="tab:purple",
            linewidth=1.2,
            label=f"max over flange pairs (largest: arms {i + 1} and {j + 1})",
        )
        ax.set_ylim(bottom=0.0)

    return _time_figure(
        rollout,
        "payload stretch: largest change of a flange-to-flange distance",
        [(f"stretch ({unit})", draw)],
        arm_key=False,
    )


def _weld_force(rollout: Rollout) -> Figure:
    series = rollout.series
    t = series["t"]
    return _time_figure(
        rollout,
        "grasp weld force (translational constraint force per weld)",
        [("force (N)", lambda ax: _arm_lines(ax, t, series["weld_force"]))],
    )


def _internal_wrench(rollout: Rollout) -> Figure:
    """Per arm, the internal force and (rigid grasps) torque: the part of its weld's wrench
    that cancels on the payload (:mod:`iiwa_coop.world.wrench`), and the weld torque itself."""
    series = rollout.series
    t, internal = series["t"], series["internal_wrench"]
    panels: list[Panel] = [
        (
            "internal force (N)",
            lambda ax: _arm_lines(ax, t, np.linalg.norm(internal[..., :3], axis=-1)),
        )
    ]
    if rollout.scenario.payload.grasp == "rigid":
        torque = np.linalg.norm(series["weld_wrench"][..., 3:], axis=-1)
        panels += [
            (
                "internal torque (N m)",
                lambda ax: _arm_lines(ax, t, np.linalg.norm(internal[..., 3:], axis=-1)),
            ),
            ("weld torque (N m)", lambda ax: _arm_lines(ax, t, torque)),
        ]
    return _time_figure(
        rollout, "internal wrench: what the welds squeeze and twist the payload with", panels
    )


CLOSEST_DRAWN = 4  # pairs drawn per clearance panel: those that came closest
SAFETY_STYLE: dict[str, Any] = {"color": "tab:red", "linestyle": "--", "linewidth": 1.2}
PAIR_COLOURS = (0, 1, 2, 4, 5, 6, 8, 9)  # tab10 but red (the safety line) and grey


def _closest_columns(values: np.ndarray, count: int) -> np.ndarray:
    """The columns of ``values`` (T, P) whose smallest (finite) entry is smallest, in order."""
    lowest = np.where(np.isfinite(values), values, np.inf).min(axis=0)
    return np.argsort(lowest, kind="stable")[:count]


def _clearance(rollout: Rollout) -> Figure:
    """The clearance of the pairs of arms, and of arms and payload (the links welded to it
    left out), that came closest, in mm, with zero (touching) and the safety distance
    drawn; measured up to the clearance horizon, where a farther pair's line stays."""
    series, s = rollout.series, rollout.scenario
    t = series["t"]
    safety_mm = 1e3 * s.physics.safety_distance
    pairs = series["arm_pairs"]

    def panel(
        values: np.ndarray, label: Callable[[int], str], first_colour: int
    ) -> Callable[[Axes], None]:
        def draw(ax: Axes) -> None:
            columns = _closest_columns(values, CLOSEST_DRAWN)
            picks = PAIR_COLOURS[first_colour : first_colour + len(columns)]
            colours = matplotlib.colormaps["tab10"](np.array(picks))
            for colour, col in zip(colours, columns, strict=True):
                x, v = envelope(t, values[:, col])
                ax.plot(x[:, 0], 1e3 * v[:, 0], color=colour, linewidth=1.0, label=label(col))
            ax.axhline(0.0, color="black", linewidth=1.0)
            ax.axhline(safety_mm, label=f"safety distance {safety_mm:g} mm", **SAFETY_STYLE)

        return draw

    panels: list[Panel] = [
        (
            "arm to arm clearance (mm)",
            panel(series["arm_clearance_m"], lambda c: f"arms {pairs[c, 0]}-{pairs[c, 1]}", 0),
        ),
        (
            "arm to payload clearance (mm)",
            panel(
                series["arm_payload_clearance_m"], lambda c: f"arm {c + 1} - payload", CLOSEST_DRAWN
            ),
        ),
    ]
    title = "closest pairs (< 0: interpenetrating)"
    return _time_figure(rollout, title, panels, arm_key=False)


def figure_builders(rollout: Rollout) -> dict[str, Callable[[], Figure]]:
    """Name -> builder for every figure this rollout has the series for."""
    series = rollout.series
    builders: dict[str, Callable[[], Figure]] = {
        "arm1_path": lambda: _arm1_path(rollout),
        "joint_angles": lambda: _joint_angles(rollout),
        "joint_speeds": lambda: _joint_speeds(rollout),
        "tracking_error": lambda: _tracking_error(rollout),
        "displacement": lambda: _displacement(rollout),
    }
    optional = {
        "lambda": ("lam", _lambda),
        "observer": ("vhat", _observer),
        "equality_residual": ("equality_residual", _equality_residual),
        "payload_stretch": ("weld_force", _payload_stretch),
        "weld_force": ("weld_force", _weld_force),
        "internal_wrench": ("internal_wrench", _internal_wrench),
        "orientation_error": ("ee_quat", _orientation_error),
        "angular_velocity": ("omega_hat", _angular_velocity),
        "clearance": ("arm_clearance_m", _clearance),
    }
    for name, (needs, build) in optional.items():
        if needs in series:
            builders[name] = partial(build, rollout)
    return builders


def save_figure(fig: Figure, path: Path, extra_format: str | None = None) -> Path:
    """Write ``path`` (PNG, 150 dpi) and, if asked, the same figure as ``pdf`` or ``svg``
    beside it. Returns the PNG's path."""
    fig.savefig(path, dpi=PNG_DPI)
    if extra_format is not None:
        fig.savefig(path.with_suffix(f".{extra_format}"))
    return path


def make_figures(rollout: Rollout, folder: str | os.PathLike) -> dict[str, Path]:
    """Write every figure the rollout has data for as ``folder/<name>.png`` (and a copy in
    ``output.figure_format``); returns name -> PNG path. Names: arm1_path, joint_angles,
    joint_speeds, tracking_error, displacement, and where recorded lambda, observer,
    equality_residual, payload_stretch, weld_force, internal_wrench, orientation_error,
    angular_velocity (pose control), clearance. Nothing is drawn for a rollout with
    no rows."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if not len(rollout.series.get("t", ())):
        return {}
    extra = rollout.scenario.output.figure_format
    out = {}
    with figure_style():
        for name, build in figure_builders(rollout).items():
            out[name] = save_figure(build(), folder / f"{name}.png", extra)
    return out


# ------------------------------------------------------------------------- communication graphs


def graph_layout(n_arms: int) -> dict[int | str, tuple[float, float]]:
    """Arms on a circle, counter-clockwise from the right (as placed in the scene); the
    command node outside it, top left, so that no edge runs through it."""
    angle = 2 * np.pi * np.arange(n_arms) / n_arms
    pos: dict[int | str, tuple[float, float]] = {
        i: (float(np.cos(a)), float(np.sin(a))) for i, a in enumerate(angle)
    }
    pos["command"] = (-1.45, 1.45)
    return pos


def draw_topology(
    ax: Axes, n_arms: int, edges: Sequence[tuple[int, int]], leaders: np.ndarray
) -> int:
    """Draw one graph: arms 1..N as nodes (leaders filled in the video's leader colour),
    the command node 0 as a star, leaders joined to it by dashed lines. Returns the
    number of arm nodes drawn."""
    graph = nx.Graph()
    graph.add_nodes_from(range(n_arms))
    graph.add_edges_from(edges)
    pos = graph_layout(n_arms)
    node_size = 520 if n_arms <= 20 else max(40, 520 * 20 // n_arms)
    nx.draw_networkx_edges(graph, pos, ax=ax, width=1.5, edge_color="0.3", node_size=node_size)
    for i in np.flatnonzero(leaders):
        (x0, y0), (x1, y1) = pos["command"], pos[int(i)]
        ax.plot([x0, x1], [y0, y1], color=LEADER_COLOUR, linestyle="--", linewidth=1.2)
    colours = [LEADER_COLOUR if leaders[i] else "white" for i in range(n_arms)]
    nodes = nx.draw_networkx_nodes(
        graph, pos, ax=ax, node_color=colours, edgecolors="black", node_size=node_size
    )
    if n_arms <= 30:
        nx.draw_networkx_labels(graph, pos, {i: str(i + 1) for i in range(n_arms)}, ax=ax)
    ax.scatter(*pos["command"], marker="*", s=600, color="gold", edgecolors="black", zorder=3)
    ax.annotate("0", pos["command"], xytext=(8, 8), textcoords="offset points")
    ax.set_xlim(-1.75, 1.3)
    ax.set_ylim(-1.3, 1.75)
    ax.set_aspect("equal")
    ax.axis("off")
    return len(nodes.get_offsets())


def id_list(ids: np.ndarray, at_most: int = MAX_LISTED_IDS) -> str:
    """'3, 5, 8, 10', or for a long list its first and last few and the count."""
    names = [str(int(i)) for i in ids]
    if len(names) <= at_most:
        return ", ".join(names)
    half = at_most // 2
    return f"{', '.join(names[:half])}, ..., {', '.join(names[-2:])} ({len(names)} arms)"


def graph_figures(
    schedule: Schedule, folder: str | os.PathLike, extra_format: str | None = None
) -> list[tuple[Path, int]]:
    """One picture per topology of the schedule, ``folder/topology_<k>.png`` (k from 1).
    Returns (path, number of arm nodes drawn) for each."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    ends = [*schedule.times_s[1:], None]
    with figure_style():
        for k, (topo, start, end) in enumerate(
            zip(schedule.topologies, schedule.times_s, ends, strict=True), start=1
        ):
            fig = Figure(figsize=(5.2, 5.6), layout="constrained")
            ax = fig.subplots()
            n_drawn = draw_topology(ax, topo.n_arms, topo.edges, topo.leaders)
            leaders = id_list(np.flatnonzero(topo.leaders) + 1)
            span = f"{start:g} s <= t < {end:g} s" if end is not None else f"t >= {start:g} s"
            ax.set_title(
                f"topology {k}: {span}\nleaders (filled): {leaders}\n"
                "dashed: a leader hears the command, node 0"
            )
            out.append((save_figure(fig, folder / f"topology_{k}.png", extra_format), n_drawn))
    return out
