"""report.md: the scenario, every metric, and links only to files that exist."""

from __future__ import annotations

import re
from pathlib import Path

from iiwa_coop.config import load_scenario
from iiwa_coop.results.report import write_report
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
