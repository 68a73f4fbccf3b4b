"""Figures: every one named in the brief is a real PNG for circle10 and rhodonea6, the
switch lines sit at the configured switch, the decimation keeps spikes, and the graph
pictures draw one node per arm, one picture per topology."""

from __future__ import annotations

import re
from dataclasses import replace

import imageio.v3 as iio
import matplotlib.colors
import numpy as np
import pytest

from iiwa_coop.config import parse_scenario
from iiwa_coop.results.plots import (
    bound_hits,
    envelope,
    figure_builders,
    figure_style,
    graph_figures,
    log_floor,
    make_figures,
    save_figure,
    switch_times_s,
    unit_for,
)
from iiwa_coop.run.assemble import build_schedule
from iiwa_coop.run.sim import simulate
from tests.conftest import load_raw

pytestmark = pytest.mark.e2e  # every test draws figures (matplotlib, Agg)

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
ALWAYS = {
    "arm1_path", "joint_angles", "joint_speeds", "tracking_error", "displacement",
    "orientation_error",
}  # fmt: skip
RECORDED = {"clearance"}  # every run's, not a hand-made rollout's
CONTROLLER = {"lambda", "observer", "equality_residual"}
PHYSICS = {"payload_stretch", "weld_force", "internal_wrench"}


def short_run(name: str, mode: str, duration_s: float, tmp_path, switch_at_s=None):
    raw = load_raw(name)
    raw.update(duration=duration_s, mode=mode)
    raw["output"]["dir"] = str(tmp_path)
    if switch_at_s is not None:
        raw["topology"]["switches"][0]["at"] = switch_at_s
    scenario, _ = parse_scenario(raw)
    rollout = simulate(scenario)
    assert rollout.status == "completed", rollout.message
    return rollout


def assert_png(path, min_bytes: int = 15_000) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > min_bytes, f"{path.name}: {len(data)} bytes"
    image = iio.imread(path)
    assert image.shape[0] >= 400 and image.shape[1] >= 400
    assert image[..., :3].std() > 5.0  # something is drawn


@pytest.fixture(scope="module")
def circle_physics(tmp_path_factory):
    return short_run("circle10", "physics", 1.0, tmp_path_factory.mktemp("runs"))


@pytest.fixture(scope="module")
def rhodonea_kinematic(tmp_path_factory):
    return short_run("rhodonea6", "kinematic", 1.0, tmp_path_factory.mktemp("runs"), 0.5)


def test_circle10_physics_has_every_figure(circle_physics, tmp_path):
    figures = make_figures(circle_physics, tmp_path)
    assert set(figures) == ALWAYS | RECORDED | CONTROLLER | PHYSICS
    for name, path in figures.items():
        assert path == tmp_path / f"{name}.png"
        assert_png(path)


def test_rhodonea6_kinematic_has_every_figure_and_the_switch(rhodonea_kinematic, tmp_path):
    figures = make_figures(rhodonea_kinematic, tmp_path)
    assert set(figures) == ALWAYS | RECORDED | CONTROLLER
    for path in figures.values():
        assert_png(path)
    switches = switch_times_s(rhodonea_kinematic)
    assert switches == pytest.approx([0.5], abs=rhodonea_kinematic.scenario.control_dt)


def test_hold_rollout_skips_the_controller_figures(circle_physics, tmp_path):
    """The hold controller records no observer or RNN signals: those figures are skipped,
    the switch times come from the schedule."""
    keep = {"t", "q", "joint_vel_cmd", "ee_pos", "ee_quat", "r_d", "v_d"}
    series = {k: v for k, v in circle_physics.series.items() if k in keep}
    figures = make_figures(replace(circle_physics, series=series), tmp_path)
    assert set(figures) == ALWAYS


@pytest.mark.parametrize(("name", "arms", "topologies"), [("circle10", 10, 1), ("rhodonea6", 6, 2)])
def test_graph_figures_draw_every_arm_per_topology(name, arms, topologies, tmp_path):
    scenario, _ = parse_scenario(load_raw(name))
    drawn = graph_figures(build_schedule(scenario), tmp_path)
    assert len(drawn) == topologies
    for k, (path, n_nodes) in enumerate(drawn, start=1):
        assert path == tmp_path / f"topology_{k}.png"
        assert n_nodes == arms
        assert_png(path, min_bytes=10_000)


def test_envelope_keeps_every_spike_and_the_extremes():
    t = np.linspace(0.0, 10.0, 10_001)
    y = np.stack([np.sin(t), 1e-6 * np.ones_like(t)], axis=1)
    y[3_337, 0] = 100.0
    y[7_001, 1] = 5.0  # a one-sample spike on a log-scale error curve
    x, v = envelope(t, y, max_points=2000)
    assert v.shape[0] <= 2000 and v.shape[1] == 2
    assert v[:, 0].max() == 100.0 and x[v[:, 0].argmax(), 0] == t[3_337]
    assert v[:, 1].max() == 5.0 and x[v[:, 1].argmax(), 1] == t[7_001]
    assert v[:, 0].min() == y[:, 0].min()
    assert np.all(np.diff(x, axis=0) >= 0)  # each line stays in time order
    x_short, v_short = envelope(t[:100], y[:100])
    np.testing.assert_array_equal(v_short, y[:100])
    np.testing.assert_array_equal(x_short[:, 0], t[:100])


def test_fault_windows_are_shaded_on_time_plots(tmp_path):
    from matplotlib.figure import Figure

    from iiwa_coop.comms.faults import fault_windows
    from iiwa_coop.results.plots import _mark_faults

    raw = load_raw("circle10")
    raw["faults"] = [
        {"type": "link_down", "edge": [1, 2], "from": 0.2, "to": 0.6},
        {"type": "sensor_noise", "std": 1e-4},
    ]
    raw.update(duration=1.0)
    scenario, _ = parse_scenario(raw)
    ax = Figure().subplots()
    _mark_faults(ax, fault_windows(scenario))
    spans = [p.get_x() for p in ax.patches], [p.get_width() for p in ax.patches]
    np.testing.assert_allclose(spans[0], [0.2, 0.0])
    np.testing.assert_allclose(spans[1], [0.4, 1.0])
    labels = ax.get_legend_handles_labels()[1]
    assert len(labels) == 2 and "link_down" in labels[0]


# ------------------------------------------------------------------ what a reader sees

UNIT = re.compile(r"\((m|mm|µm|nm|m/s|mm/s|µm/s|nm/s|rad|rad/s|N|s|1/\(m s\))\)$")
ARM = re.compile(r"arm \d+")


def curves(ax) -> list:
    """The data lines of an axes (not the axhline/axvline markers)."""
    return [line for line in ax.lines if len(line.get_xdata()) > 2]


def legend_texts(fig) -> list[str]:
    return [text.get_text() for legend in fig.legends for text in legend.get_texts()]


def drawn_figures(rollout, tmp_path):
    """name -> Figure, each drawn and saved (so tick labels and offset texts exist)."""
    out = {}
    with figure_style():
        for name, build in figure_builders(rollout).items():
            fig = build()
            save_figure(fig, tmp_path / f"{name}.png")
            out[name] = fig
    return out


@pytest.fixture(scope="module")
def circle_figures(circle_physics, tmp_path_factory):
    return drawn_figures(circle_physics, tmp_path_factory.mktemp("figs"))


def test_every_axis_names_its_unit_and_has_no_offset_text(circle_figures):
    for name, fig in circle_figures.items():
        for ax in fig.axes:
            if not ax.get_ylabel():  # a colour bar
                continue
            assert UNIT.search(ax.get_ylabel()), (name, ax.get_ylabel())
            assert UNIT.search(ax.get_xlabel()) or not ax.get_xlabel(), (name, ax.get_xlabel())
            assert ax.xaxis.get_offset_text().get_text() == "", name
            assert ax.yaxis.get_offset_text().get_text() == "", (name, ax.get_ylabel())
        assert fig.axes[-1].get_xlabel() == "time t (s)" or name == "arm1_path"


def test_legend_lists_exactly_the_curves_drawn(circle_physics, circle_figures):
    """Every labelled curve is in the one legend, once; no entry without an artist."""
    n_arms = circle_physics.scenario.arms.count
    for name, fig in circle_figures.items():
        texts = legend_texts(fig)
        assert len(texts) == len(set(texts)), name
        labelled = {
            artist.get_label()
            for ax in fig.axes
            for artist in [*ax.lines, *ax.collections, *ax.patches]
            if not artist.get_label().startswith("_")
        }
        assert set(texts) == labelled, name
        for ax in fig.axes:
            arms = [line.get_label() for line in curves(ax) if ARM.fullmatch(line.get_label())]
            if arms:  # one curve per arm
                assert sorted(arms) == sorted(f"arm {i + 1}" for i in range(n_arms)), name
    stretch = circle_figures["payload_stretch"]
    assert len(curves(stretch.axes[0])) == 1
    (text,) = legend_texts(stretch)
    assert re.fullmatch(r"max over flange pairs \(largest: arms \d+ and \d+\)", text)


def test_joints_are_coloured_by_joint_and_bound_hits_named(circle_physics, circle_figures):
    n_arms = circle_physics.scenario.arms.count
    fig = circle_figures["joint_angles"]
    ax = fig.axes[0]
    by_label = {}
    for line in curves(ax):
        by_label.setdefault(line.get_label(), []).append(line.get_color())
    joints = {f"joint {k}" for k in range(1, 8)}
    assert joints <= set(legend_texts(fig))
    lines_per_joint = {}
    for line in curves(ax):
        colour = tuple(np.round(matplotlib.colors.to_rgba(line.get_color()), 6))
        lines_per_joint[colour] = lines_per_joint.get(colour, 0) + 1
    assert sorted(lines_per_joint.values()) == [n_arms] * 7  # 7 colours, one line per arm
    bound_styles = [line.get_linestyle() for line in ax.lines if len(line.get_xdata()) == 2]
    assert bound_styles == ["--", "--"]


def test_bound_hits_found_where_a_joint_reaches_its_bound():
    t = np.linspace(0.0, 1.0, 101)
    y = np.zeros((101, 2, 7))
    y[40:, 1, 3] = 1.5  # arm 2, joint 4 on the upper bound from t = 0.4 s
    y[70:, 0, 6] = -1.4995  # arm 1, joint 7 within tolerance of the lower bound
    y[:, 0, 0] = 1.49  # 10 mrad short: not a hit
    hits = bound_hits(t, y, -1.5, 1.5)
    assert hits == [(1, 3, pytest.approx(0.4), 1.5), (0, 6, pytest.approx(0.7), -1.5)]


def test_arm1_path_has_equal_aspect_and_the_desired_path_on_top(circle_figures):
    plane = circle_figures["arm1_path"].axes[0]
    actual, desired = (line for line in plane.lines if len(line.get_xdata()) > 2)
    assert desired.get_zorder() > actual.get_zorder()
    assert plane.get_aspect() == 1.0
    assert plane.get_xlabel() == "x displacement (mm)"  # a 0.1 m circle, from its start


def test_figure_format_writes_a_copy(circle_physics, tmp_path):
    s = circle_physics.scenario
    svg = s.model_copy(update={"output": s.output.model_copy(update={"figure_format": "svg"})})
    figures = make_figures(replace(circle_physics, scenario=svg), tmp_path)
    for name, png in figures.items():
        assert png.suffix == ".png"
        assert png.with_suffix(".svg").read_text().lstrip().startswith("<?xml"), name
    bad = {**s.model_dump(mode="json"), "output": {"figure_format": "gif"}}
    with pytest.raises(Exception, match="figure_format"):
        parse_scenario(bad)


def test_log_floor_ignores_an_exact_start_and_float_dust():
    error = np.r_[0.0, 1e-15, np.full(1000, 3e-5)]
    assert log_floor(error) == pytest.approx(1e-5)
    assert log_floor(np.zeros(4)) is None


def test_units_follow_the_size_of_the_values():
    assert unit_for(np.array([0.2])) == (1e-3, "mm")
    assert unit_for(np.array([-3e-5, 1e-6])) == (1e-6, "µm")
    assert unit_for(np.array([1.5])) == (1.0, "m")
    assert unit_for(np.zeros(3)) == (1.0, "m")


def test_compare_fig3_says_its_normalisation_and_keeps_a_flat_axis_in_metres(circle_physics):
    """Circle in x-y: x and y are divided by the path's extent, z is absolute;
    the log axes start at the data's floor, not at float dust near 1e-14."""
    from iiwa_coop.run.compare import fig3_tracking_error

    series = dict(circle_physics.series)
    series["ee_pos"] = series["ee_pos"].copy()
    series["ee_pos"][0, :, 2] += 1e-16  # an exact start: dust that must not set the floor
    with figure_style():
        fig = fig3_tracking_error({"rnn": replace(circle_physics, series=series)})
    labels = [ax.get_ylabel() for ax in fig.axes]
    x_mm, y_mm = 1e3 * np.ptp(series["r_d"][:, :2], axis=0)
    assert labels == [f"x error / {x_mm:.3g} mm", f"y error / {y_mm:.3g} mm", "z error (m)"]
    assert "metres" in fig.axes[2].get_title(loc="left")
    for ax in fig.axes:
        assert ax.get_ylim()[0] > 1e-12


def test_observer_figure_has_one_unit_and_an_all_zero_panel_says_so(circle_physics):
    """circle10 moves in the xy plane: every panel in the same speed unit, and the z panel,
    whose estimates and v_d are all zero, spans -1..1 with a note, not +-0.04."""
    assert not np.any(circle_physics.series["vhat"][:, :, 2])
    with figure_style():
        fig = figure_builders(circle_physics)["observer"]()
    labelled = [ax for ax in fig.axes if ax.get_ylabel()]
    units = {re.search(r"\((.*)\)$", ax.get_ylabel()).group(1) for ax in labelled}
    assert units == {"mm/s"}
    z_panel = next(ax for ax in labelled if "i,z" in ax.get_ylabel())
    assert z_panel.get_ylim() == (-1.0, 1.0)
    assert [t.get_text() for t in z_panel.texts] == ["all zero: nothing moves along z"]
    x_panel = next(ax for ax in labelled if "i,x" in ax.get_ylabel())
    assert not x_panel.texts
    assert max(map(abs, x_panel.get_ylim())) > 10.0  # tens of mm/s: the circle's 62.8 at most


def test_sweep_metric_labels_name_their_units_in_the_size_they_have():
    from iiwa_coop.sweep.report import metric_label, metric_scale

    assert metric_label("tracking_error_max_m") == "tracking error max (m)"
    assert metric_label("joint_velocity_excess_max_rad_s") == "joint velocity excess max (rad/s)"
    assert metric_label("internal_torque_max_nm") == "internal torque max (N m)"
    assert metric_label("weld_force_max_n") == "weld force max (N)"
    assert metric_label("observer_error_max") == "observer error max (m/s)"
    assert metric_label("infeasible_steps") == "infeasible steps (periods)"
    assert metric_scale("tracking_error_max_m", np.array([3.2e-3, 3.6e-3])) == (1e-3, "mm")
    assert metric_scale("stretch_max_m", np.array([1e-5, 2e-5])) == (1e-6, "µm")
    assert metric_scale("infeasible_steps", np.array([0.0, 4.0])) == (1.0, None)
    assert metric_label("tracking_error_max_m", "mm") == "tracking error max (mm)"
