"""Figures: every one named in the brief is a real PNG for circle10 and rhodonea6, the
switch lines sit at the configured switch, the decimation keeps spikes, and the graph
pictures draw one node per arm, one picture per topology."""

from __future__ import annotations

from dataclasses import replace

import imageio.v3 as iio
import numpy as np
import pytest

from iiwa_coop.build import build_schedule
from iiwa_coop.config import parse_scenario
from iiwa_coop.plots import envelope, graph_figures, make_figures, switch_times_s
from iiwa_coop.sim import simulate
from tests.conftest import load_raw

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
ALWAYS = {"arm1_path", "joint_angles", "joint_speeds", "position_error", "displacement"}
CONTROLLER = {"lambda", "observer_error", "equality_residual"}
PHYSICS = {"payload_stretch", "weld_force"}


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
    assert set(figures) == ALWAYS | CONTROLLER | PHYSICS
    for name, path in figures.items():
        assert path == tmp_path / f"{name}.png"
        assert_png(path)


def test_rhodonea6_kinematic_has_every_figure_and_the_switch(rhodonea_kinematic, tmp_path):
    figures = make_figures(rhodonea_kinematic, tmp_path)
    assert set(figures) == ALWAYS | CONTROLLER
    for path in figures.values():
        assert_png(path)
    switches = switch_times_s(rhodonea_kinematic)
    assert switches == pytest.approx([0.5], abs=rhodonea_kinematic.scenario.control_dt)


def test_hold_rollout_skips_the_controller_figures(circle_physics, tmp_path):
    """The hold controller records no observer or RNN signals: those figures are skipped,
    the switch times come from the schedule."""
    keep = {"t", "q", "joint_vel_cmd", "ee_pos", "r_d", "v_d"}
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

    from iiwa_coop.faults import fault_windows
    from iiwa_coop.plots import _mark_faults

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
