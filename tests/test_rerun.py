"""The Rerun recording of a run, read back with Rerun's own reader and CLI.

A short physics run of circle10 through a misbehaving network (packet loss all run, link
4-9 down for a window, leader 5 lost) writes ``run.rrd`` at its end (``output.rerun``);
the recording's entities, row counts and values are checked against the run's own
``timeseries.npz`` and against MuJoCo's kinematics.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

rerun = pytest.importorskip("rerun", reason="the rerun extra: pip install -e '.[rerun]'")

from rerun.chunk import RrdReader  # noqa: E402

from iiwa_coop.errors import EnvironmentProblem  # noqa: E402
from iiwa_coop.results import rerun as export  # noqa: E402
from iiwa_coop.results.metrics import tracking_error  # noqa: E402
from iiwa_coop.run.runner import run_scenario  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FAULTS = (
    "faults=[{type: packet_loss, probability: 0.2}, "
    "{type: link_down, edge: [4, 9], from: 0.1, to: 0.2}, {type: leader_loss, arm: 5, at: 0.25}]"
)
N_PERIODS = 300


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rerun")
    result = run_scenario(
        ROOT / "scenarios" / "circle10_faults.yaml",
        [
            "duration=0.3",
            FAULTS,
            "output.video=false",
            "output.plots=false",
            "output.rerun=true",
            f"output.dir={out}",
        ],
    )
    assert result.rollout.status == "completed"
    assert result.folder is not None
    return result.folder


def _chunks(path: Path) -> dict[str, list]:
    """Entity path -> its chunks' record batches (Rerun's own reader)."""
    out: dict[str, list] = {}
    for chunk in RrdReader(path).store().stream():
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out


def _column(batches: list, name: str) -> list:
    return [v for b in batches for v in b.column(name).to_pylist()]


def _times_ns(batches: list) -> np.ndarray:
    """The ``sim_time`` column (a duration) in integer nanoseconds."""
    parts = [b.column("sim_time").to_numpy().astype("timedelta64[ns]") for b in batches]
    return np.concatenate(parts).astype(np.int64)


def _series(folder: Path) -> dict[str, np.ndarray]:
    with np.load(folder / "timeseries.npz") as z:
        return {k: z[k] for k in z.files}


def test_the_recording_holds_the_scene_the_graph_and_the_signals(run_folder):
    chunks = _chunks(run_folder / "run.rrd")
    wanted = [
        "/scene/world/cylinders",
        "/scene/arm1/link3",
        "/scene/arm1/link3/capsules",
        "/scene/arm10/link7",
        "/scene/payload",
        "/scene/flanges",
        "/scene/desired_path",
        "/scene/payload_trace",
        "/graph/communication",
        "/faults/events",
        "/signals/tracking_error_m",
        "/signals/observer_error_m_s",
        "/signals/formation_error_m",
        "/signals/weld_force_n",
        "/signals/payload_stretch_m",
        "/signals/lambda",
        "/signals/infeasible",
        "/signals/messages_lost",
        "/signals/fault_active",
    ]
    assert [p for p in wanted if p not in chunks] == []


def test_every_recorded_period_is_one_row_on_the_simulated_time_line(run_folder):
    chunks, series = _chunks(run_folder / "run.rrd"), _series(run_folder)
    assert len(series["t"]) == N_PERIODS
    t_ns = np.round(series["t"] * 1e9).astype(np.int64)
    for path in ("/signals/weld_force_n", "/scene/arm3/link5", "/scene/payload", "/scene/flanges"):
        rows = [b for b in chunks[path] if "sim_time" in b.schema.names]
        times = _times_ns(rows)
        assert len(times) == N_PERIODS, path
        np.testing.assert_array_equal(times, t_ns)


def test_the_series_equal_timeseries_npz_exactly(run_folder):
    chunks, series = _chunks(run_folder / "run.rrd"), _series(run_folder)

    def values(path: str) -> np.ndarray:
        rows = [b for b in chunks[path] if "Scalars:scalars" in b.schema.names]
        return np.array(_column(rows, "Scalars:scalars"), np.float64)

    np.testing.assert_array_equal(values("/signals/weld_force_n"), series["weld_force"])
    np.testing.assert_array_equal(values("/signals/lambda"), series["lam"].reshape(N_PERIODS, -1))
    np.testing.assert_array_equal(values("/signals/messages_lost")[:, 0], series["messages_lost"])
    assert series["messages_lost"].sum() > 0  # packet loss did drop messages
    np.testing.assert_array_equal(values("/signals/fault_active"), series["fault_active"])
    np.testing.assert_array_equal(values("/signals/tracking_error_m"), tracking_error(series))


def test_the_links_are_posed_where_mujoco_puts_the_flanges(run_folder):
    """Each arm's last link, from the recording's transform (float32) and the flange site's
    offset in it, lands on the flange position the run measured (float64)."""
    chunks, series = _chunks(run_folder / "run.rrd"), _series(run_folder)
    from iiwa_coop.config import load_scenario
    from iiwa_coop.run.assemble import build_scene_checked

    scenario, _ = load_scenario(run_folder / "scenario.yaml")
    scene = build_scene_checked(scenario)
    model = scene.model
    worst = 0.0
    for arm in (1, 6, 10):
        batches = chunks[f"/scene/arm{arm}/link7"]
        pos = np.array(_column(batches, "Transform3D:translation"), float).reshape(-1, 3)
        xyzw = np.array(_column(batches, "Transform3D:quaternion"), float).reshape(-1, 4)
        site = int(scene.flange_site_ids[arm - 1])
        assert model.body(model.site_bodyid[site]).name == f"arm{arm}/link7"
        local = model.site_pos[site]
        for k in (0, N_PERIODS // 2, N_PERIODS - 1):
            rot = np.empty(9)
            mujoco.mju_quat2Mat(rot, xyzw[k, [3, 0, 1, 2]] / np.linalg.norm(xyzw[k]))
            flange = pos[k] + rot.reshape(3, 3) @ local
            worst = max(worst, float(np.abs(flange - series["ee_pos"][k, arm - 1]).max()))
    assert worst < 2e-6  # float32 over ~1 m


def test_the_capsules_lie_where_mujoco_puts_their_geoms(run_folder):
    """A link's capsules, from the recording (static shapes in the link's frame, the
    link's pose at a period), against MuJoCo's own geom poses at that period's joints:
    each capsule's two end points (Rerun's runs from its translation along its z)."""
    chunks, series = _chunks(run_folder / "run.rrd"), _series(run_folder)
    from iiwa_coop.config import load_scenario
    from iiwa_coop.run.assemble import build_scene_checked

    scenario, _ = load_scenario(run_folder / "scenario.yaml")
    scene = build_scene_checked(scenario)
    model, data, k = scene.model, scene.make_data(), N_PERIODS - 1
    data.qpos[scene.qpos_adr] = series["q"][k]
    data.qpos[scene.payload_qpos_adr : scene.payload_qpos_adr + 3] = series["payload_pos"][k]
    data.qpos[scene.payload_qpos_adr + 3 : scene.payload_qpos_adr + 7] = series["payload_quat"][k]
    mujoco.mj_kinematics(model, data)
    for body in ("arm4/link2", "arm4/link6", "payload"):
        pose = chunks[f"/scene/{body}"]
        at = np.array(_column(pose, "Transform3D:translation"), float).reshape(-1, 3)[k]
        xyzw = np.array(_column(pose, "Transform3D:quaternion"), float).reshape(-1, 4)[k]
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, xyzw[[3, 0, 1, 2]] / np.linalg.norm(xyzw))
        rot = rot.reshape(3, 3)
        shapes = chunks[f"/scene/{body}/capsules"]
        starts = np.array(_column(shapes, "Capsules3D:translations"), float).reshape(-1, 3)
        lengths = np.array(_column(shapes, "Capsules3D:lengths"), float).ravel()
        quats = np.array(_column(shapes, "Capsules3D:quaternions"), float).reshape(-1, 4)
        b = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
        geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] == b
                 and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE]  # fmt: skip
        assert len(geoms) == len(starts) > 0
        for g, start, length, q in zip(geoms, starts, lengths, quats, strict=True):
            local = np.empty(9)
            mujoco.mju_quat2Mat(local, q[[3, 0, 1, 2]] / np.linalg.norm(q))
            axis = rot @ local.reshape(3, 3)[:, 2]
            ends = [at + rot @ start, at + rot @ start + length * axis]
            half = model.geom_size[g, 1] * data.geom_xmat[g].reshape(3, 3)[:, 2]
            truth = [data.geom_xpos[g] - half, data.geom_xpos[g] + half]
            np.testing.assert_allclose(ends, truth, atol=5e-6)


def test_the_graph_drops_the_link_that_is_down_and_the_lost_leader(run_folder):
    chunks = _chunks(run_folder / "run.rrd")
    batches = chunks["/graph/communication"]
    times = _times_ns(batches) / 1e9
    edges = _column(batches, "GraphEdges:edges")
    cut = {"first": "4", "second": "9"}
    states = {
        round(float(t), 4): {(e["first"], e["second"]) for e in es}
        for t, es in zip(times, edges, strict=True)
    }
    assert sorted(states) == [0.0, 0.1, 0.2, 0.25]
    assert (cut["first"], cut["second"]) in states[0.0]
    assert (cut["first"], cut["second"]) not in states[0.1]
    assert (cut["first"], cut["second"]) in states[0.2]
    assert ("0", "5") in states[0.2] and ("0", "5") not in states[0.25]


def test_without_rerun_the_export_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)
    with pytest.raises(EnvironmentProblem, match=r"pip install -e '\.\[rerun\]'"):
        export.import_rerun()


@pytest.mark.e2e
def test_export_writes_a_recording_rerun_verifies(run_folder, tmp_path):
    folder = tmp_path / run_folder.name
    shutil.copytree(run_folder, folder)
    (folder / "run.rrd").unlink()
    proc = subprocess.run(
        [sys.executable, "-m", "iiwa_coop.cli", "export", str(folder), "--rerun"],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert f"recording: {folder / 'run.rrd'}" in proc.stdout
    cli = shutil.which("rerun", path=str(Path(sys.executable).parent))
    assert cli is not None
    verify = subprocess.run(
        [cli, "rrd", "verify", str(folder / "run.rrd")],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert verify.returncode == 0, verify.stderr
    a, b = _series(folder), _series(run_folder)
    np.testing.assert_array_equal(a["weld_force"], b["weld_force"])
    assert set(_chunks(folder / "run.rrd")) == set(_chunks(run_folder / "run.rrd"))


@pytest.mark.e2e
@pytest.mark.slow
def test_a_sweep_exports_each_kept_run_and_its_metrics_table(tmp_path):
    """Two kept runs (keep: timeseries, on local Ray) as their own entity trees, with the
    result lines' metrics as the table's rows."""
    import json

    import yaml

    body = {
        "name": "rr",
        "base": str(ROOT / "scenarios" / "circle10.yaml"),
        "set": {"mode": "kinematic", "duration": 0.2, "output.video": False,
                "output.plots": False},
        "grid": {"controller.k": [0, 10]},
        "keep": "timeseries",
    }  # fmt: skip
    spec = tmp_path / "sweep.yaml"
    spec.write_text(yaml.safe_dump(body, sort_keys=False))
    sweep = subprocess.run(
        [sys.executable, "-m", "iiwa_coop.cli", "sweep", str(spec), "--workers", "1",
         "--out", str(tmp_path / "out")],
        capture_output=True, text=True, timeout=600, cwd=ROOT, check=False,
    )  # fmt: skip
    assert sweep.returncode == 0, sweep.stderr
    (folder,) = (tmp_path / "out").iterdir()
    proc = subprocess.run(
        [sys.executable, "-m", "iiwa_coop.cli", "export", str(folder), "--rerun"],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    chunks = _chunks(folder / "run.rrd")
    lines = sorted(
        (json.loads(line) for line in (folder / "results.jsonl").read_text().splitlines()),
        key=lambda line: line["id"],
    )
    assert len(lines) == 2
    for line in lines:
        run = folder / "runs" / line["id"]
        series = _series(run)
        weld = f"/runs/{line['id']}/signals/tracking_error_m"
        rows = [b for b in chunks[weld] if "Scalars:scalars" in b.schema.names]
        values = np.array(_column(rows, "Scalars:scalars"), np.float64)
        np.testing.assert_array_equal(values, tracking_error(series))
        assert f"/runs/{line['id']}/scene/arm1/link4" in chunks
    table = chunks["/sweep/metrics"]
    ids = [row for (row,) in _column(table, "id")]
    assert ids == [line["id"] for line in lines]
    maxima = [row for (row,) in _column(table, "tracking_error_max_m")]
    assert maxima == [line["metrics"]["tracking_error_max_m"] for line in lines]


def test_the_blueprint_names_the_views_with_their_units(run_folder):
    reader = RrdReader(run_folder / "run.rrd")
    (blueprint,) = reader.blueprints()
    names = set()
    for chunk in reader.store(store=blueprint).stream():
        batch = chunk.to_record_batch()
        for column in batch.schema.names:
            if column.endswith("display_name"):
                names |= {v for row in batch.column(column).to_pylist() for v in (row or [])}
    titles = {sig.title for sig in export.signals(export.read_run(run_folder))}
    assert "communication graph in force" in names and "faults and topology switches" in names
    assert any(n.endswith("arms, payload trace, desired path") for n in names)
    assert titles <= names and "weld force (N)" in titles
