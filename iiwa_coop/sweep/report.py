"""A sweep folder's statistics: ``results.csv``, ``figures/`` and ``report.md``.

Built from ``sweep.yaml`` and ``results.jsonl`` alone (``iiwa-coop sweep-report FOLDER``
rebuilds them after a resume or for a sweep run elsewhere). A grid point is one set of
varied values; its runs are its seeds. Per grid point: the success rate with its 95 %
Wilson score interval (a run that diverged, raised or was lost counts as a failure), and
the median and maximum of each metric. Figures: each metric per value of each varied key
(box and points, log scale where the values span more than two decades), a heatmap of the
median and of the success rate over the first two varied keys, success rates with their
intervals, and the ECDF of the first metric over seeds per grid point.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shlex
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from iiwa_coop.errors import shorten
from iiwa_coop.results import outputs
from iiwa_coop.results.plots import LENGTH_UNITS, SPEED_UNITS, unit_for
from iiwa_coop.results.rerun import RECORDING_FILE, read_run, write_sweep_recording
from iiwa_coop.run.assemble import build_scene_checked, build_schedule
from iiwa_coop.sweep.execute import RESULTS, load_folder
from iiwa_coop.sweep.spec import SUMMARY_METRICS, Sweep, format_value, scenario_of

Z95 = 1.959963984540054  # standard normal quantile of 0.975
DPI = 110
MAX_ECDF_CURVES = 16
LABEL_CHARS = 16  # a varied value longer than this is cut in a label
MAX_COLOURS = 6  # a second varied key with at most this many values colours the points


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (Wilson 1927): the p for which
    ``|k/n - p| <= z sqrt(p (1 - p) / n)``. (nan, nan) for n = 0."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (max(0.0, centre - half), min(1.0, centre + half))


def ecdf(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted values and the fraction of values <= each: F(x_(i)) = i / n."""
    x = np.sort(np.asarray(values, float))
    return x, np.arange(1, len(x) + 1) / len(x)


def metric(line: dict[str, Any], key: str) -> float:
    """A metric of a results line as a float; nan where the run did not record it."""
    value = line.get("metrics", {}).get(key)
    if key == "period_cost_per_arm_ms":
        value = period_cost_per_arm_ms(line.get("metrics", {}))
    return float(value) if isinstance(value, int | float) and value is not None else math.nan


def period_cost_per_arm_ms(metrics: dict[str, Any]) -> float | None:
    """Wall milliseconds per control period per arm, after the first period (start-up)."""
    try:
        running_s = metrics["wall_time_s"] - metrics["startup_s"]
        return 1e3 * running_s / (metrics["steps"] - 1) / metrics["arms"]
    except (KeyError, TypeError, ZeroDivisionError):
        return None


def point_label(point: dict[str, Any]) -> str:
    return (
        ", ".join(f"{short(k)}={shorten(format_value(v), LABEL_CHARS)}" for k, v in point.items())
        or "base"
    )


def short(key: str) -> str:
    """The last part of a key path (``controller.k`` -> ``k``), for axis labels."""
    parts = key.split(".")
    return parts[-1] if parts[-1] not in ("probability", "steps", "std") else ".".join(parts[-2:])


def write_report(folder: str | os.PathLike) -> Path:
    """``results.csv``, ``figures/*.png`` and ``report.md`` of a sweep folder."""
    path = Path(folder)
    sweep, lines = load_folder(path)
    write_csv(path / "results.csv", sweep, lines)
    figures = make_figures(path / "figures", sweep, lines)
    text = report_text(path, sweep, lines, figures)
    outputs.write_text(path / "report.md", text)
    return path / "report.md"


def write_csv(path: Path, sweep: Sweep, lines: list[dict[str, Any]]) -> None:
    seen = {k for line in lines for k in line.get("metrics", {})}
    metric_keys = [k for k in SUMMARY_METRICS if k in seen] + sorted(seen - set(SUMMARY_METRICS))
    head = ["id", "seed", *sweep.varied_keys, "status", "success", "message", "host"]
    head += ["task_wall_s", "simulate_s", *(f"metric.{k}" for k in metric_keys)]
    rows = []
    for line in sorted(lines, key=lambda ln: ln["id"]):
        row = [line["id"], line.get("seed")]
        row += [_cell(line["overrides"].get(k)) for k in sweep.varied_keys]
        row += [line["status"], line.get("success"), line.get("message", ""), line.get("host")]
        row += [line.get("task_wall_s"), line.get("simulate_s")]
        row += [_cell(line.get("metrics", {}).get(k)) for k in metric_keys]
        rows.append(row)
    outputs.write_text(path, _csv_text(head, rows))


def _csv_text(head: list[str], rows: list[list[Any]]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(head)
    writer.writerows(rows)
    return buffer.getvalue()


def _cell(value: Any) -> Any:
    return json.dumps(value) if isinstance(value, list | dict) else value


def groups(sweep: Sweep, lines: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    """Result lines per grid point (in the sweep's order), keyed by the point's label."""
    order: dict[str, list[dict[str, Any]]] = {}
    for run in sweep.runs:
        order.setdefault(point_label(run.point), [])
    for line in sorted(lines, key=lambda ln: ln["id"]):
        order.setdefault(point_label(line["overrides"]), []).append(line)
    return order


def _scalar_keys(sweep: Sweep) -> list[str]:
    """Varied keys with at least two distinct numbers or strings among their values."""
    keys = []
    for key in sweep.varied_keys:
        values = {json.dumps(run.point.get(key)) for run in sweep.runs}
        scalar = all(isinstance(run.point.get(key), int | float | str) for run in sweep.runs)
        if scalar and len(values) >= 2:
            keys.append(key)
    return keys


def _values_of(sweep: Sweep, key: str) -> list[Any]:
    values = list(dict.fromkeys(run.point[key] for run in sweep.runs if key in run.point))
    return sorted(values) if all(isinstance(v, int | float) for v in values) else values


def _log_scale(values: np.ndarray) -> bool:
    good = values[np.isfinite(values) & (values > 0)]
    return good.size > 1 and good.max() / good.min() > 100


def make_figures(folder: Path, sweep: Sweep, lines: list[dict[str, Any]]) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    made = []
    keys = _scalar_keys(sweep)
    for key in keys:
        others = [k for k in keys if k != key and len(_values_of(sweep, k)) <= MAX_COLOURS]
        by = others[0] if others else None
        made.append(_by_key_figure(folder / f"by_{short(key)}.png", sweep, lines, key, by))
    if len(keys) >= 2:
        made.append(_heatmap_figure(folder / "heatmap.png", sweep, lines, keys[0], keys[1]))
    made.append(_success_figure(folder / "success.png", sweep, lines))
    made.append(_ecdf_figure(folder / "ecdf.png", sweep, lines))
    return made


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    return path


def _by_key_figure(path: Path, sweep: Sweep, lines: list[dict], key: str, by: str | None) -> Path:
    """One panel per metric: its values over the seeds, per value of ``key``; the points
    coloured by the value of ``by`` (another varied key), if any."""
    metrics = sweep.spec.metrics
    fig = Figure(figsize=(4.2 * len(metrics), 3.6), layout="constrained")
    values = _values_of(sweep, key)
    colours = {json.dumps(v): f"C{i}" for i, v in enumerate(_values_of(sweep, by))} if by else {}
    rng = np.random.default_rng(0)
    for ax, name in zip(fig.subplots(1, len(metrics), squeeze=False)[0], metrics, strict=True):
        scale = metric_scale(name, np.array([metric(ln, name) for ln in lines]))[0]
        per_value = [
            np.array([metric(ln, name) for ln in lines if ln["overrides"].get(key) == v]) / scale
            for v in values
        ]
        finite = [v[np.isfinite(v)] for v in per_value]
        positions = np.arange(len(values))
        if any(len(v) for v in finite):
            ax.boxplot(
                [v if len(v) else [np.nan] for v in finite], positions=positions,
                widths=0.5, showfliers=False,
            )  # fmt: skip
        for pos, value in zip(positions, values, strict=True):
            at = [ln for ln in lines if _at(ln, key, value) and np.isfinite(metric(ln, name))]
            y = np.array([metric(ln, name) for ln in at]) / scale
            c = [colours.get(json.dumps(ln["overrides"].get(by)), "C0") for ln in at]
            ax.scatter(pos + rng.uniform(-0.15, 0.15, len(y)), y, s=8, alpha=0.5, c=c)
        _metric_axis(ax, sweep, name, np.concatenate(finite) if finite else np.array([]), scale)
        ax.set_xticks(positions, [format_value(v) for v in values])
        ax.set_xlabel(key)
        ax.grid(alpha=0.3)
    if by:
        handles = [Line2D([], [], marker="o", linestyle="", color=c) for c in colours.values()]
        labels = [
            f"{short(by)}={shorten(format_value(json.loads(v)), LABEL_CHARS)}" for v in colours
        ]
        fig.legend(handles, labels, loc="outside right upper", fontsize=7)
    bounds = any(success_bounds(sweep, name) for name in metrics)
    note = "; dashed red: the success bound" if bounds else ""
    fig.suptitle(f"{sweep.name}: metrics per {key} (each point a run{note})", fontsize=10)
    return _save(fig, path)


# Metrics whose name carries no unit suffix, and counts.
METRIC_UNITS = {
    "observer_error_max": "m/s",
    "equality_residual_max": "m/s",
    "lambda_abs_max": "m/s",
    "infeasible_steps": "periods",
    "rnn_step_cap_periods": "periods",
    "mujoco_warnings": "count",
    "steps": "periods",
    "arms": "count",
}
UNIT_SUFFIXES = (  # longest first
    ("_rad_s", "rad/s"), ("_m_s", "m/s"), ("_nm", "N m"), ("_rad", "rad"), ("_m", "m"),
    ("_n", "N"), ("_s", "s"),
)  # fmt: skip


def metric_unit(name: str) -> str | None:
    """A metric's unit, from METRIC_UNITS or its name's suffix (None: none known)."""
    if name in METRIC_UNITS:
        return METRIC_UNITS[name]
    return next((unit for suffix, unit in UNIT_SUFFIXES if name.endswith(suffix)), None)


def metric_label(name: str, unit: str | None = None) -> str:
    """``tracking_error_max_m`` -> ``tracking error max (m)``: words, then the unit (or
    ``unit``, the one the values are shown in)."""
    own = metric_unit(name)
    suffix = next((f for f, u in UNIT_SUFFIXES if u == own and name.endswith(f)), "")
    words = name[: len(name) - len(suffix)].replace("_", " ")
    shown = unit or own
    return f"{words} ({shown})" if shown else words


def metric_scale(name: str, values: np.ndarray) -> tuple[float, str | None]:
    """(scale, unit) to show a metric in: lengths and speeds in the SI unit that suits
    their size (m, mm, um; m/s, mm/s, ...) as the run figures do, others as they are."""
    units = {"m": LENGTH_UNITS, "m/s": SPEED_UNITS}.get(metric_unit(name) or "")
    finite = values[np.isfinite(values)]
    if units is None or not finite.size:
        return 1.0, None
    return unit_for(finite, units)


def success_bounds(sweep: Sweep, name: str) -> list[float]:
    """The numbers the success criteria compare metric ``name`` with."""
    want = sweep.spec.success.get(name)
    if not isinstance(want, dict):
        return []
    return [float(v) for v in want.values() if isinstance(v, int | float)]


def _metric_axis(ax: Axes, sweep: Sweep, name: str, values: np.ndarray, scale: float = 1.0) -> None:
    """A metric's y axis as the run figures draw theirs: its label with the unit, log
    scale over more than two decades, no offset, the success bound drawn, and an all-zero
    panel spanning -1..1 with a note (not matplotlib's +-0.04)."""
    ax.set_ylabel(metric_label(name, metric_scale(name, values * scale)[1]), fontsize=8)
    finite = values[np.isfinite(values)]
    if _log_scale(finite):
        ax.set_yscale("log")
    else:
        ax.ticklabel_format(axis="y", useOffset=False)
    for bound in success_bounds(sweep, name):
        ax.axhline(bound / scale, color="red", linestyle="--", linewidth=1, label="success bound")
    if finite.size and not np.any(finite) and not success_bounds(sweep, name):
        ax.set_ylim(-1.0, 1.0)
        ax.text(0.5, 0.62, "all zero", transform=ax.transAxes, ha="center", color="0.3")


def _heatmap_figure(path: Path, sweep: Sweep, lines: list[dict], kx: str, ky: str) -> Path:
    """Median of the first metric and success rate over two varied keys."""
    xs, ys = _values_of(sweep, kx), _values_of(sweep, ky)
    name = sweep.spec.metrics[0]
    median = np.full((len(ys), len(xs)), np.nan)
    rate = np.full((len(ys), len(xs)), np.nan)
    for i, y in enumerate(ys):
        for j, x in enumerate(xs):
            cell = [ln for ln in lines if _at(ln, kx, x) and _at(ln, ky, y)]
            vals = np.array([metric(ln, name) for ln in cell])
            if np.isfinite(vals).any():
                median[i, j] = np.nanmedian(vals)
            if cell:
                rate[i, j] = sum(is_success(sweep, ln) for ln in cell) / len(cell)
    fig = Figure(figsize=(10, 4.2), layout="constrained")
    ax_m, ax_s = fig.subplots(1, 2)
    log = _log_scale(median.ravel())
    shown = np.log10(median) if log else median
    title = f"median {metric_label(name)}" + (", log10" if log else "")
    _cells(fig, ax_m, shown, xs, ys, kx, ky, title,
           [[_num(v) for v in row] for row in median], "viridis")  # fmt: skip
    _cells(fig, ax_s, rate, xs, ys, kx, ky, "success rate",
           [[f"{v:.0%}" if np.isfinite(v) else "-" for v in row] for row in rate], "RdYlGn",
           (0.0, 1.0))  # fmt: skip
    fig.suptitle(f"{sweep.name}: {short(kx)} x {short(ky)}", fontsize=10)
    return _save(fig, path)


def _at(line: dict[str, Any], key: str, value: Any) -> bool:
    return line["overrides"].get(key) == value


def _cells(
    fig: Figure,
    ax: Axes,
    grid: np.ndarray,
    xs: list[Any],
    ys: list[Any],
    kx: str,
    ky: str,
    title: str,
    text: list[list[str]],
    cmap: str,
    limits: tuple[float | None, float | None] = (None, None),
) -> None:
    """One heatmap panel: ``grid[i, j]`` at (xs[j], ys[i]), each cell labelled ``text[i][j]``."""
    low, high = limits
    image = ax.imshow(grid, origin="lower", cmap=cmap, aspect="auto", vmin=low, vmax=high)
    fig.colorbar(image, ax=ax)
    ax.set_xticks(range(len(xs)), [format_value(v) for v in xs])
    ax.set_yticks(range(len(ys)), [format_value(v) for v in ys])
    ax.set_xlabel(kx)
    ax.set_ylabel(ky)
    ax.set_title(title, fontsize=9)
    for i, row in enumerate(text):
        for j, label in enumerate(row):
            shade = float(np.asarray(image.norm(grid[i, j])))  # 0..1 along the colour map
            light = bool(np.isfinite(grid[i, j])) and shade > 0.6
            colour = "black" if light else "white"
            ax.text(j, i, label, ha="center", va="center", fontsize=7, color=colour)


def is_success(sweep: Sweep, line: dict[str, Any]) -> bool:
    """Success, from the criteria in sweep.yaml (edit them there and rebuild the report)."""
    return line["status"] == "completed" and sweep.success(line.get("metrics", {}))


def _num(value: float) -> str:
    return "-" if not np.isfinite(value) else f"{value:.2g}"


def _success_figure(path: Path, sweep: Sweep, lines: list[dict]) -> Path:
    rows = [(label, cell) for label, cell in groups(sweep, lines).items()]
    fig = Figure(figsize=(7, 1.2 + 0.28 * len(rows)), layout="constrained")
    ax = fig.subplots()
    for i, (_, cell) in enumerate(rows):
        k, n = sum(is_success(sweep, ln) for ln in cell), len(cell)
        lo, hi = wilson_interval(k, n)
        if n:
            ax.errorbar(k / n, i, xerr=[[k / n - lo], [hi - k / n]], fmt="o", color="C0", capsize=3)
    ax.set_yticks(range(len(rows)), [f"{label} (n={len(c)})" for label, c in rows], fontsize=7)
    ax.set_xlim(-0.02, 1.02)
    ax.set_xlabel("success rate, 95 % Wilson interval")
    ax.invert_yaxis()
    ax.grid(alpha=0.3)
    ax.set_title(f"{sweep.name}: success\n({_criteria(sweep)})", fontsize=8)
    return _save(fig, path)


def _ecdf_figure(path: Path, sweep: Sweep, lines: list[dict]) -> Path:
    name = sweep.spec.metrics[0]
    fig = Figure(figsize=(7, 4.2), layout="constrained")
    ax = fig.subplots()
    cells = list(groups(sweep, lines).items())
    every = max(1, math.ceil(len(cells) / MAX_ECDF_CURVES))
    values_all = []
    for label, cell in cells[::every]:
        values = np.array([metric(ln, name) for ln in cell])
        values = values[np.isfinite(values)]
        if values.size:
            x, f = ecdf(values)
            ax.step(x, f, where="post", label=f"{label} (n={values.size})")
            values_all.append(values)
    if values_all and _log_scale(np.concatenate(values_all)):
        ax.set_xscale("log")
    for bound in success_bounds(sweep, name):
        ax.axvline(bound, color="red", linestyle="--", linewidth=1, label="success bound")
    if ax.get_xscale() == "linear":
        ax.ticklabel_format(axis="x", useOffset=False)
    ax.set_xlabel(metric_label(name))
    ax.set_ylabel("fraction of runs <= x")
    ax.set_ylim(0.0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, loc="lower right")
    shown = "" if every == 1 else f" (every {every}th grid point)"
    ax.set_title(f"{sweep.name}: ECDF over seeds{shown}", fontsize=9)
    return _save(fig, path)


_SYMBOLS = {"le": "<=", "lt": "<", "ge": ">=", "gt": ">", "eq": "=="}


def _criteria(sweep: Sweep) -> str:
    parts = []
    for key, want in sweep.spec.success.items():
        if isinstance(want, dict):
            parts += [f"{key} {_SYMBOLS[op]} {format_value(v)}" for op, v in want.items()]
        else:
            parts.append(f"{key} = {format_value(want)}")
    return ", ".join(parts) or "status completed"


def reproduce_command(sweep: Sweep, line: dict[str, Any]) -> str:
    """The ``iiwa-coop run`` command that repeats a run of the sweep."""
    base = sweep.base_path
    try:
        shown = os.path.relpath(base)
    except ValueError:
        shown = str(base)
    shown = shown if not shown.startswith("../..") else str(base)
    items = " ".join(f"--set {shlex.quote(item)}" for item in line["set"])
    return f"iiwa-coop run {shlex.quote(shown)} {items}".strip()


def worst(lines: list[dict[str, Any]], name: str, n: int = 5) -> list[dict[str, Any]]:
    """Runs that did not complete first, then the largest ``name``."""

    def rank(line: dict[str, Any]) -> tuple[int, float]:
        value = metric(line, name)
        return (line["status"] == "completed", -value if np.isfinite(value) else -math.inf)

    return sorted(lines, key=rank)[:n]


def report_text(folder: Path, sweep: Sweep, lines: list[dict], figures: list[Path]) -> str:
    spec = sweep.spec
    statuses: dict[str, int] = {}
    for line in lines:
        statuses[line["status"]] = statuses.get(line["status"], 0) + 1
    state = "complete" if len(lines) == len(sweep.runs) else "INCOMPLETE (resume it)"
    successes = sum(is_success(sweep, ln) for ln in lines)
    lo, hi = wilson_interval(successes, len(lines))
    out = [
        f"# Sweep {sweep.name}",
        "",
        f"- base: `{sweep.base_path}`; runs: {len(lines)} of {len(sweep.runs)} recorded, {state}",
        "- outcome: " + ", ".join(f"{n} {s}" for s, n in sorted(statuses.items())),
        f"- success ({_criteria(sweep)}): {successes}/{len(lines)} = "
        f"{_rate(successes, len(lines))}, 95 % Wilson interval [{lo:.3f}, {hi:.3f}]",
        f"- workers' hosts: {', '.join(sorted({str(ln.get('host')) for ln in lines}))}",
        "",
        "## Per grid point",
        "",
        _point_table(sweep, lines),
        "",
        "## Figures",
        "",
    ]
    out += [f"![{p.stem}](figures/{p.name})" for p in figures]
    out += ["", f"## Worst five runs (by {spec.metrics[0]}; runs that did not complete first)", ""]
    for line in worst(lines, spec.metrics[0]):
        value = metric(line, spec.metrics[0])
        message = f" ({line['message'][:160]})" if line.get("message") else ""
        out.append(f"- run {line['id']}, {point_label(line['overrides'])}, seed {line['seed']}: "
                   f"{line['status']}{message}, {spec.metrics[0]} = {_num(value)}")  # fmt: skip
        out.append(f"  `{reproduce_command(sweep, line)}`")
    out += ["", f"Rebuild: `iiwa-coop sweep-report {folder}`; raw data: `{RESULTS}`.", ""]
    return "\n".join(out)


def _rate(k: int, n: int) -> str:
    return f"{k / n:.3f}" if n else "-"


def _point_table(sweep: Sweep, lines: list[dict]) -> str:
    names = sweep.spec.metrics
    head = ["grid point", "runs", "success", "95 % Wilson"]
    head += [f"median {m}" for m in names] + [f"max {m}" for m in names]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, cell in groups(sweep, lines).items():
        k, n = sum(is_success(sweep, ln) for ln in cell), len(cell)
        lo, hi = wilson_interval(k, n)
        cols = [label, str(n), f"{k}/{n}", f"[{lo:.3f}, {hi:.3f}]" if n else "-"]
        for fn in (np.nanmedian, np.nanmax):
            for m in names:
                vals = np.array([metric(ln, m) for ln in cell])
                cols.append(_num(fn(vals)) if np.isfinite(vals).any() else "-")
        rows.append("| " + " | ".join(cols) + " |")
    return "\n".join(rows)


def write_recording(folder: str | os.PathLike) -> Path:
    """``folder/run.rrd``: every kept run (``runs/<id>/`` with a ``timeseries.npz``) as its
    own entity tree, and each result line's scalar metrics as a table (Rerun). A kept run
    without its ``scenario.yaml`` (``keep: timeseries``) is the base scenario with the
    run's ``--set`` overrides, as the sweep ran it."""
    path = Path(folder)
    sweep, lines = load_folder(path)
    runs = []
    for run in sweep.runs:
        kept = path / "runs" / run.id
        if not (kept / "timeseries.npz").is_file():
            continue
        scenario = None
        if not (kept / "scenario.yaml").is_file():
            scenario, _ = scenario_of(sweep.base_raw, list(run.overrides))
        data = read_run(kept, scenario)
        runs.append((data, build_scene_checked(data.scenario), build_schedule(data.scenario)))
    table = [_table_row(sweep, line) for line in sorted(lines, key=lambda ln: ln["id"])]
    return write_sweep_recording(path / RECORDING_FILE, sweep.name, runs, table)


def _table_row(sweep: Sweep, line: dict[str, Any]) -> dict[str, Any]:
    """One result line as the recording's table row: id, seed, the varied values, status,
    success and the scalar metrics (lists are left to results.csv)."""
    row: dict[str, Any] = {"id": line["id"], "seed": line.get("seed")}
    row |= {k: line["overrides"].get(k) for k in sweep.varied_keys}
    row |= {"status": line["status"], "success": str(line.get("success"))}
    metrics = line.get("metrics", {})
    row |= {
        k: metrics[k]
        for k in SUMMARY_METRICS
        if isinstance(metrics.get(k), int | float) and not isinstance(metrics.get(k), bool)
    }
    return row
