"""Sweeps on a real Ray instance, through the command line: local, a cluster on this machine,
SIGINT and --resume, a diverging run and a worker killed with SIGKILL."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import psutil
import pytest
import yaml

from iiwa_coop.cli import main
from iiwa_coop.sweep.spec import TIMING_METRICS
from tests.conftest import HANG_S, ROOT, SCENARIOS, wait_until

pytestmark = pytest.mark.e2e  # every test starts the command line, and Ray

CIRCLE10 = SCENARIOS / "circle10.yaml"
LOOPBACK = ("127.0.0.1", "::1", "::ffff:127.0.0.1")
QUIET = {"output.video": False, "output.plots": False}
PLUG_IN = {"controller.method": "examples.my_controller:ConsensusArm"}


def _sweep_file(tmp_path: Path, **body) -> Path:
    body = {"name": "t", "base": str(CIRCLE10)} | body
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(body, sort_keys=False))
    return path


def _sweep(*args: str, timeout: float = HANG_S, **popen) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "iiwa_coop.cli", "sweep", *args],
        capture_output=True, text=True, timeout=timeout, cwd=ROOT, **popen,
    )  # fmt: skip


def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "iiwa_coop.cli", "sweep", *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
    )  # fmt: skip


def _folder(out: Path) -> Path:
    (folder,) = out.iterdir()
    return folder


def _lines(folder: Path) -> list[dict]:
    text = (folder / "results.jsonl").read_text()
    assert text == "" or text.endswith("\n"), "a half-written line"
    return [json.loads(line) for line in text.splitlines()]


def _finished(out: Path) -> int:
    """Lines in the sweep folder under ``out`` so far (0 before it exists)."""
    results = [path / "results.jsonl" for path in out.glob("*")]
    return len(_lines(results[0].parent)) if results and results[0].exists() else 0


def _untimed(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k not in TIMING_METRICS}


def _assert_same_as_iiwa_coop_run(line: dict, tmp_path: Path) -> Path:
    """The run, repeated through ``iiwa-coop run`` with the line's overrides, gives the same
    summary.json key for key except the timings. Returns its run folder."""
    out = tmp_path / f"cli-{line['id']}"
    sets = [arg for item in line["set"] for arg in ("--set", item)]
    assert main(["run", str(CIRCLE10), "--quiet", *sets, "--set", f"output.dir={out}"]) == 0
    run_folder = _folder(out)
    summary = json.loads((run_folder / "summary.json").read_text())
    assert {"scenario.yaml", "summary.json", "timeseries.npz"} <= set(summary.pop("outputs"))
    assert summary.keys() == line["metrics"].keys()
    assert _untimed(line["metrics"]) == _untimed(summary)
    return run_folder


def _listening(processes: list[psutil.Process]) -> list[tuple[str, str]]:
    found = []
    for proc in processes:
        try:
            found += [(proc.name(), c.laddr.ip) for c in proc.net_connections(kind="inet")
                      if c.status == psutil.CONN_LISTEN]  # fmt: skip
        except psutil.Error:
            continue
    return found


def _six_run_sweep(tmp_path: Path, **extra) -> Path:
    return _sweep_file(
        tmp_path, set={"mode": "kinematic", "duration": 0.3} | QUIET,
        grid={"controller.k": [0, 10]}, seeds=3,
        success={"status": "completed", "tracking_error_max_m": {"le": 2.0e-3}}, **extra,
    )  # fmt: skip


def test_a_six_run_sweep_on_local_ray_equals_iiwa_coop_run(tmp_path, capsys):
    path = _six_run_sweep(tmp_path, keep="timeseries")
    proc = _sweep(str(path), "--workers", "2", "--out", str(tmp_path / "out"))
    assert proc.returncode == 0, proc.stderr
    assert "6 runs (2 grid x 3 seeds); 6 to run; estimated" in proc.stdout
    folder = _folder(tmp_path / "out")
    lines = _lines(folder)
    assert sorted(line["id"] for line in lines) == [f"{i:04d}" for i in range(6)]
    assert {line["status"] for line in lines} == {"completed"}
    csv_rows = (folder / "results.csv").read_text().splitlines()
    assert len(csv_rows) == 7 and csv_rows[0].startswith("id,seed,controller.k,status")
    report = (folder / "report.md").read_text()
    assert "runs: 6 of 6 recorded, complete" in report
    for figure in ("by_k", "success", "ecdf"):
        assert (folder / "figures" / f"{figure}.png").stat().st_size > 10_000
    stored = yaml.safe_load((folder / "sweep.yaml").read_text())
    assert stored["version"] and len(stored["runs"]) == 6
    for line in sorted(lines, key=lambda ln: ln["id"]):
        assert line["seed"] == line["metrics"]["seed"] and line["host"] == socket.gethostname()
        assert line["success"] == (line["metrics"]["tracking_error_max_m"] <= 2.0e-3)
        cli_folder = _assert_same_as_iiwa_coop_run(line, tmp_path)
        mine = np.load(folder / "runs" / line["id"] / "timeseries.npz")
        theirs = np.load(cli_folder / "timeseries.npz")
        assert mine.files == theirs.files
        for key in mine.files:
            assert np.array_equal(mine[key], theirs[key]), key


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


RAY_ENV = dict(
    os.environ,
    RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0",
    RAY_USAGE_STATS_ENABLED="0",
    # a raylet waits this long for its agents, a node for its raylet (a loaded machine)
    RAY_agent_register_timeout_ms="300000",
    RAY_raylet_start_wait_time_s="300",
)
RAY_CLI = str(Path(sys.executable).parent / "ray")


def _ray_head_node(*args: str, cpus: int) -> subprocess.Popen:
    """``ray start --head --block`` on 127.0.0.1 with ``args``."""
    return subprocess.Popen(
        [RAY_CLI, "start", "--head", "--block", "--node-ip-address", "127.0.0.1",
         "--num-cpus", str(cpus), "--include-dashboard=false", "--disable-usage-stats", *args],
        env=RAY_ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip


# A second node joining the head, as ``ray start --address`` makes one (a raylet and its
# agents), on 127.0.0.1: ``ray start`` itself refuses to join with Ray's single-machine
# switch on, and without it resolves 127.0.0.1 to this machine's outside address. It
# prints its raylet's pid and stops its processes on SIGTERM.
JOIN = """
import signal, sys, time
from ray._private.node import Node
from ray._private.parameter import RayParams
gcs, cpus, *ports = sys.argv[1:]
names = ("dashboard_agent_listen_port", "metrics_agent_port", "runtime_env_agent_port",
         "metrics_export_port")
params = RayParams(node_ip_address="127.0.0.1", gcs_address=gcs, num_cpus=int(cpus),
                   **{name: int(port) for name, port in zip(names, ports)})
node = Node(params, head=False, shutdown_at_exit=True, spawn_reaper=True)
signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
print(node.all_processes["raylet"][0].process.pid, flush=True)
while True:
    time.sleep(1)
"""


def _ray_join(address: str, cpus: int) -> tuple[subprocess.Popen, psutil.Process]:
    """A second node joining the cluster at ``address``: its process and its raylet."""
    ports = [str(_free_port()) for _ in range(4)]
    node = subprocess.Popen(
        [sys.executable, "-c", JOIN, address, str(cpus), *ports],
        env=RAY_ENV, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    assert node.stdout is not None
    return node, psutil.Process(int(node.stdout.readline()))


def _wait_for_nodes(address: str, count: int, *nodes: subprocess.Popen) -> None:
    """Until ``ray status`` shows ``count`` live nodes."""
    hung = time.monotonic() + HANG_S  # a hang, not a slow machine, fails here
    while True:
        status = subprocess.run(
            [RAY_CLI, "status", "--address", address], env=RAY_ENV,
            capture_output=True, text=True, timeout=HANG_S,
        )  # fmt: skip
        active = status.stdout.split("Pending:")[0].count("node_")
        if status.returncode == 0 and active >= count:
            return
        assert all(node.poll() is None for node in nodes), "a Ray node ended"
        assert time.monotonic() < hung, f"{count} nodes did not start: {status.stdout}"
        time.sleep(1)


@contextlib.contextmanager
def _ray_head(cpus: int) -> Iterator[tuple[str, subprocess.Popen]]:
    """``ray start --head`` on 127.0.0.1 in a subprocess: its address and process. Stopped
    on the way out by ending that process (``ray start --block`` stops what it started),
    not with ``ray stop``, which would stop every Ray on the machine."""
    port = _free_port()
    temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's sockets live there
    head = _ray_head_node("--port", str(port), "--temp-dir", temp_dir, cpus=cpus)
    try:
        _wait_for_nodes(f"127.0.0.1:{port}", 1, head)
        yield f"127.0.0.1:{port}", head
    finally:
        head.terminate()
        head.wait(timeout=HANG_S)


@pytest.mark.slow
def test_the_same_sweep_on_a_ray_cluster_started_with_ray_start(tmp_path):
    """The sweep joins a ``ray start --head`` cluster with ``--address``."""
    with _ray_head(cpus=2) as (address, head):
        path = _six_run_sweep(tmp_path)
        proc = _sweep(str(path), "--address", address, "--out", str(tmp_path / "o"))
        assert proc.returncode == 0, proc.stderr
        assert "on the cluster at 127.0.0.1:" in proc.stdout
        lines = _lines(_folder(tmp_path / "o"))
        assert sorted(line["id"] for line in lines) == [f"{i:04d}" for i in range(6)]
        for line in lines[:2]:
            _assert_same_as_iiwa_coop_run(line, tmp_path)
        (tmp_path / "plug-in").mkdir()
        plugin = _sweep_file(
            tmp_path / "plug-in", set={"mode": "kinematic", "duration": 0.2} | QUIET | PLUG_IN,
            seeds=2, success={"status": "completed"},
        )  # fmt: skip
        proc = _sweep(str(plugin), "--address", address, "--out", str(tmp_path / "p"))
        assert proc.returncode == 0, proc.stderr  # the cluster's workers import the plug-in
        assert [line["status"] for line in _lines(_folder(tmp_path / "p"))] == ["completed"] * 2
        cluster = [psutil.Process(head.pid), *psutil.Process(head.pid).children(recursive=True)]
        listening = _listening(cluster)
        assert any(name == "gcs_server" for name, _ in listening)
        assert all(ip in LOOPBACK for _, ip in listening), listening


@pytest.mark.slow
def test_sigint_keeps_what_finished_and_resume_runs_only_the_missing(tmp_path):
    path = _sweep_file(
        tmp_path, set={"mode": "kinematic", "duration": 1.5} | QUIET,
        grid={"controller.k": [0, 10]}, seeds=4,
    )  # fmt: skip
    out = tmp_path / "out"
    proc = _start(str(path), "--workers", "1", "--grace", "0", "--out", str(out))
    try:
        wait_until(lambda: _finished(out) >= 2, proc, "two runs recorded")
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=HANG_S)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    folder = _folder(out)
    first = _lines(folder)
    done = len(first)
    assert 2 <= done < 8 and len({line["id"] for line in first}) == done
    assert "INCOMPLETE" in (folder / "report.md").read_text()
    again = _sweep("--resume", str(folder), "--workers", "2")
    assert again.returncode == 0, again.stderr
    assert f"8 runs (2 grid x 4 seeds); {8 - done} to run;" in again.stdout
    lines = _lines(folder)
    assert lines[:done] == first
    assert sorted(line["id"] for line in lines) == [f"{i:04d}" for i in range(8)]
    assert "runs: 8 of 8 recorded, complete" in (folder / "report.md").read_text()


def _titled(root: psutil.Process, title: str) -> psutil.Process | None:
    """The descendant whose command line Ray set to ``ray::<task name>``."""
    for child in root.children(recursive=True):
        try:
            if " ".join(child.cmdline()).startswith(f"ray::{title}"):
                return child
        except psutil.Error:
            continue
    return None


def _by_id(folder: Path) -> dict[str, dict]:
    """The results lines by run id, each id once."""
    lines = _lines(folder)
    by_id = {line["id"]: line for line in lines}
    assert len(by_id) == len(lines), "a run recorded twice"
    return by_id


def _same_runs(folder: Path, reference: Path, ids: list[str]) -> None:
    """Each run's untimed metrics and time series equal the reference sweep's, to the bit."""
    mine, theirs = _by_id(folder), _by_id(reference)
    assert sorted(mine) == sorted(theirs) == ids
    for run_id in ids:
        assert _untimed(mine[run_id]["metrics"]) == _untimed(theirs[run_id]["metrics"]), run_id
        with (
            np.load(folder / "runs" / run_id / "timeseries.npz") as a,
            np.load(reference / "runs" / run_id / "timeseries.npz") as b,
        ):
            assert a.files == b.files and all(np.array_equal(a[k], b[k]) for k in a.files)


@pytest.mark.slow
@pytest.mark.e2e
def test_a_sweep_outlives_a_lost_node_and_resumes_after_its_driver_is_killed(tmp_path):
    """A head (1 CPU, ``ray start --head``) and a second node (1 CPU) joining it, both on
    127.0.0.1 (listening on loopback only). The second node's raylet is killed (SIGKILL)
    while it runs a task: the sweep finishes on the head, each run recorded once. Then the
    same sweep on the head alone, its driver killed (SIGKILL) after two lines, and
    ``--resume``: every run once, each equal to the first sweep's to the bit (metrics but
    the timings, time series)."""
    path = _sweep_file(
        tmp_path, set={"mode": "kinematic", "duration": 2.0} | QUIET, seeds=5, keep="timeseries",
    )  # fmt: skip
    ids = [f"{i:04d}" for i in range(5)]
    with _ray_head(cpus=1) as (address, head):
        node, raylet = _ray_join(address, cpus=1)
        try:
            _wait_for_nodes(address, 2, head, node)
            joined = [psutil.Process(node.pid), *psutil.Process(node.pid).children(recursive=True)]
            listening = _listening(joined)
            assert any(name == "raylet" for name, _ in listening)
            assert all(ip in LOOPBACK for _, ip in listening), listening
            proc = _start(str(path), "--address", address, "--out", str(tmp_path / "lost"))
            try:
                deadline = time.monotonic() + 300
                while _titled(raylet, "iiwa-coop run") is None:
                    assert time.monotonic() < deadline and proc.poll() is None, proc.stderr
                    time.sleep(0.1)
                assert _finished(tmp_path / "lost") < len(ids)
                raylet.kill()
                stdout, stderr = proc.communicate(timeout=600)
            finally:
                proc.kill()
        finally:
            node.terminate()
            node.wait(timeout=60)
        assert proc.returncode == 0, stderr
        assert "recorded 5/5 runs (5 completed)" in stdout
        reference = _folder(tmp_path / "lost")
        assert {line["status"] for line in _by_id(reference).values()} == {"completed"}

        out = tmp_path / "resumed"
        proc = _start(str(path), "--address", address, "--out", str(out))
        try:
            deadline = time.monotonic() + 300
            while _finished(out) < 2:
                assert time.monotonic() < deadline and proc.poll() is None, proc.stderr
                time.sleep(0.05)
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=60)
        finally:
            proc.kill()
        folder = _folder(out)
        assert 2 <= len(_by_id(folder)) < len(ids)
        again = _sweep("--resume", str(folder), "--address", address, timeout=600)
        assert again.returncode == 0, again.stderr
        _same_runs(folder, reference, ids)


@pytest.mark.slow
def test_a_diverging_run_and_a_killed_worker_are_recorded_and_the_sweep_completes(tmp_path):
    """Run 0001 diverges (a 1e30 kg payload); the worker of run 0002 is killed with SIGKILL,
    and again on Ray's one retry: it is recorded as lost. Everything listens on loopback."""
    path = _sweep_file(
        tmp_path, set={"mode": "physics", "duration": 0.3} | QUIET,
        samples=[{"payload.mass": 2.0}, {"payload.mass": 1.0e30}, {"duration": 300.0}],
    )  # fmt: skip
    proc = _start(str(path), "--workers", "2", "--out", str(tmp_path / "out"))
    try:
        driver = psutil.Process(proc.pid)
        killed: list[int] = []
        while len(killed) < 2:
            assert proc.poll() is None, proc.communicate()
            worker = _titled(driver, "iiwa-coop run 0002")
            if worker is not None and worker.pid not in killed:
                if not killed:
                    everyone = [driver, *driver.children(recursive=True)]
                    listening = _listening(everyone)
                    assert listening and all(ip in LOOPBACK for _, ip in listening), listening
                worker.send_signal(signal.SIGKILL)
                killed.append(worker.pid)
            time.sleep(0.1)
        stdout, stderr = proc.communicate(timeout=HANG_S)
    finally:
        proc.kill()
    assert proc.returncode == 0, stderr
    lines = {line["id"]: line for line in _lines(_folder(tmp_path / "out"))}
    assert lines["0000"]["status"] == "completed"
    assert lines["0001"]["status"] == "diverged"
    assert "state exploded" in lines["0001"]["message"]
    assert lines["0002"]["status"] == "lost" and "Worker" in lines["0002"]["message"]
    assert "recorded 3/3 runs (1 completed, 1 diverged, 1 lost)" in stdout


@pytest.mark.slow
def test_keep_all_brings_each_run_folder_back_from_its_worker(tmp_path):
    """``keep: all``: the run's own folder (scenario, summary, series, figures, report),
    written on the worker and carried back through Ray into ``runs/<id>/``."""
    path = _sweep_file(
        tmp_path, set={"mode": "kinematic", "duration": 0.2, "output.video": False},
        seeds=[5], keep="all",
    )  # fmt: skip
    proc = _sweep(str(path), "--workers", "1", "--out", str(tmp_path / "out"))
    assert proc.returncode == 0, proc.stderr
    folder = _folder(tmp_path / "out")
    run = folder / "runs" / "0000"
    names = {p.relative_to(run).as_posix() for p in run.rglob("*") if p.is_file()}
    assert {"scenario.yaml", "summary.json", "timeseries.npz", "report.md"} <= names
    assert any(name.startswith("figures/") and name.endswith(".png") for name in names)
    (line,) = _lines(folder)
    summary = json.loads((run / "summary.json").read_text())
    files = summary.pop("outputs")  # the folder's own list of what it holds, not a metric
    assert summary == line["metrics"] and summary["seed"] == 5
    assert set(files) <= names
