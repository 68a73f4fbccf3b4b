"""report.md: the scenario, every metric, and links only to files that exist."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from iiwa_coop.config import load_scenario
from iiwa_coop.results.report import (
    LIST_NOTE,
    list_summary,
    metrics_table,
    parameter_lines,
    write_report,
)
from tests.conftest import SCENARIOS

LINK = re.compile(r"\]\(([^)]+)\)")


def test_report_links_only_existing_files(tmp_path):
    scenario, _ = load_scenario(SCENARIOS / "rhodonea6.yaml", [f"output.dir={tmp_path}"])
    folder = tmp_path / "run"
    (folder / "figures").mkdir(parents=True)
    present = {name: folder / "figures" / f"{name}.png" for name in ("weld_force", "joint_angles")}
    for path in present.values():
        path.write_bytes(b"png")
    figures = {**present, "lambda": folder / "figures" / "lambda.png"}  # lambda: not drawn
    graph = folder / "figures" / "topology_1.png"
    graph.write_bytes(b"png")
    graphs = [graph, folder / "figures" / "topology_2.png"]  # the second is missing
    metrics = {
        "scenario": "rhodonea6", "status": "completed", "tracking_error_max_m": 1.25e-4,
        "total_s": 2.5,  # before the report was written: summary.json has the final one
    }  # fmt: skip
    warnings = ["a warning", "a warning"]

    path = write_report(folder, scenario, metrics, figures, graphs, folder / "video.mp4", warnings)

    text = path.read_text()
    assert path == folder / "report.md"
    links = LINK.findall(text)
    assert links == [  # the video is missing; figures in the paper's order
        "figures/topology_1.png",
        "figures/joint_angles.png",
        "figures/weld_force.png",
    ]
    assert all((folder / link).is_file() for link in links)
    assert text.startswith("# rhodonea6\n")
    assert "| tracking_error_max_m | 1.250e-04 |" in text
    assert "total_s" not in text
    assert "leaders [1, 3]; switches at 5 s to leaders [2, 6]" in text
    assert text.count("a warning") == 1
    assert "video" not in text.lower().split("## metrics")[1]


def test_report_links_the_video_when_there_is_one(tmp_path):
    scenario, _ = load_scenario(SCENARIOS / "circle10.yaml", [f"output.dir={tmp_path}"])
    video = tmp_path / "video.mp4"
    video.write_bytes(b"mp4")
    path = write_report(tmp_path, scenario, {"status": "completed"}, {}, [], video, [])
    assert LINK.findall(path.read_text()) == ["video.mp4"]
    assert Path(tmp_path / LINK.findall(path.read_text())[0]).is_file()


def test_the_resolved_scenario_writes_orientation_hold_and_reads_back_the_same(tmp_path):
    from iiwa_coop.config import scenario_to_yaml

    scenario, _ = load_scenario(SCENARIOS / "circle10.yaml")
    assert [p.type for p in scenario.trajectory.orientation] == ["hold"]  # the default
    text = scenario_to_yaml(scenario)
    assert "  orientation: hold\n" in text and "orientation: []" not in text
    written = tmp_path / "scenario.yaml"
    written.write_text(text)
    again, _ = load_scenario(written)
    np.testing.assert_array_equal(
        again.trajectory.build().rotation(np.linspace(0, 10, 5)),
        scenario.trajectory.build().rotation(np.linspace(0, 10, 5)),
    )
    assert "orientation hold" in "\n".join(parameter_lines(scenario))


def test_lists_are_printed_as_min_median_max_with_three_figures():
    values = [[0.1234567, -2.0, 3.3], [1e-14, 7.0, 2.5]]
    flat = np.ravel(values)
    expected = f"{flat.min():.3g} / {np.median(flat):.3g} / {flat.max():.3g} (n=6)"
    assert list_summary(values) == expected == "-2 / 1.31 / 7 (n=6)"
    assert list_summary([5.0, 9.999]) == "[5, 9.999]"
    assert list_summary(["a", 1.0]) is None
    table = metrics_table({"weld_force_static_n": [float(k) for k in range(10)]})
    assert table[2] == "| weld_force_static_n | 0 / 4.5 / 9 (n=10) |"
    assert table[-1] == LIST_NOTE


def test_point_welds_report_zero_torque_and_say_why_the_flanges_turn(tmp_path):
    """A real physics run on point grasps: MuJoCo's weld torques are round-off (under
    1e-9 N m), reported as 0 with the reason; the flanges' orientation error is said to be
    the flanges', beside the payload's own."""
    from iiwa_coop.run.runner import run_scenario

    overrides = ["duration=0.2", "output.video=false", "output.plots=false"]
    result = run_scenario(SCENARIOS / "circle10.yaml", overrides, write=False)
    metrics, scenario = result.metrics, result.rollout.scenario
    assert scenario.payload.grasp == "point"
    assert 0.0 <= metrics["weld_torque_max_nm"] < 1e-9
    rows = {row.split(" | ")[0][2:]: row for row in metrics_table(metrics, scenario)[2:]}
    assert rows["weld_torque_max_nm"].startswith("| weld_torque_max_nm | 0: point welds carry")
    assert rows["internal_torque_max_nm"].startswith("| internal_torque_max_nm | 0: point")
    flange = rows["orientation_error_max_rad"]
    assert "point welds let turn" in flange
    assert f"the payload's own: {metrics['payload_orientation_error_max_rad']:.3e} rad" in flange
