"""Running a sweep on Ray: one task per batch of runs, results appended to the sweep folder
per run as they come.

Without ``--address`` a local Ray instance is started with ``--workers`` CPUs, bound to the
loopback interface, and shut down at the end; with one, the sweep joins that cluster. The
runs still to do go to Ray in batches (:mod:`iiwa_coop.sweep.batches`): a task
(:func:`run_batch_task`) runs each run of its batch as :func:`run_task` does, one after
another on one CPU (:data:`~iiwa_coop.sweep.batches.TASK_THREADS`; Ray runs as many tasks
at once as there are CPUs), the runs that share a compiled model sharing it, and returns
one result per run. A run parses the base scenario with its overrides exactly as ``iiwa-coop
run`` does and returns its summary; Ray reuses worker processes, so imports and numba's
compiled kernels (loaded from its on-disk cache) are paid once per worker.

What comes back is appended to ``results.jsonl`` at once, one whole line per run, flushed
and fsynced, with SIGINT and SIGTERM held over the write. A run that diverges or raises is a
result like any other, and only that run's. A worker killed under a task is retried once
(``max_retries=1``); a batch of several runs that is lost again goes back to the queue as
one task per run, so that only a run whose own task is lost twice is recorded as ``lost``.
SIGINT or SIGTERM stops scheduling, lets the running tasks finish for ``grace_s`` (a second
signal: at once), cancels the rest and keeps everything that finished; ``--resume`` then
runs only the runs that have no line.
"""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import sys
import tempfile
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from iiwa_coop import __version__
from iiwa_coop.arms.plugins import allow_plugins, plugin_policy
from iiwa_coop.errors import ConfigError
from iiwa_coop.results import outputs
from iiwa_coop.sweep.batches import TASK_THREADS, batch_size, plan_batches
from iiwa_coop.sweep.spec import Run, Sweep, SweepFile, estimate_cost_s, scenario_of

if TYPE_CHECKING:  # the runner loads MuJoCo: only the Ray task imports it, at run time
    from iiwa_coop.run.batch import SceneCache
    from iiwa_coop.run.runner import RunResult

RESULTS = "results.jsonl"
SWEEP_FILE = "sweep.yaml"
RECORDED = ("completed", "diverged", "invalid", "raised", "lost")  # a result; else missing
EXIT_DONE, EXIT_INCOMPLETE, EXIT_SIGINT, EXIT_SIGTERM = 0, 1, 130, 143


def run_task(
    base_raw: dict[str, Any],
    run: dict[str, Any],
    keep: str,
    plugins: dict[str, list[str]],
    loop: str = "auto",
    scenes: SceneCache | None = None,
) -> dict[str, Any]:
    """One run, on a Ray worker: the base mapping with the run's ``--set`` overrides, as
    ``iiwa-coop run BASE --set ...`` parses and runs it, with the plug-ins the sweep's
    process allows (``plugins``: :func:`~iiwa_coop.arms.plugins.plugin_policy`), through the
    ``loop`` of :class:`~iiwa_coop.run.sim.Simulation`, its scene from ``scenes`` (a batch's,
    shared with its other runs; default: its own). Never raises for a run's own failure:
    bad input is ``invalid``, an exception ``raised``, with its message."""
    from iiwa_coop.run.batch import SceneCache
    from iiwa_coop.run.runner import run_scenario

    allow_plugins(**plugins)
    scenes = scenes or SceneCache()

    started = time.perf_counter()
    out: dict[str, Any] = {"id": run["id"], "host": socket.gethostname(), "pid": os.getpid()}
    try:
        with tempfile.TemporaryDirectory(prefix="iiwa-coop-run-") as tmp:
            extra = [f"output.dir={json.dumps(tmp)}"] if keep == "all" else []
            scenario, warnings = scenario_of(base_raw, [*run["set"], *extra])
            result = run_scenario(
                scenario, write=keep == "all", warnings=warnings, loop=loop,
                prepare=scenes.prepare, clearance_series=keep != "summary",
            )  # fmt: skip
            out["files"] = _kept_files(result, keep)
        metrics = result.metrics
        out |= {"status": metrics["status"], "message": metrics.get("message", "")}
        out |= {"metrics": metrics, "warnings": result.warnings}
    except ConfigError as err:
        out |= {"status": "invalid", "message": str(err)}
    except Exception as err:  # a bug or a library failure: this run's result, not the sweep's
        out |= {"status": "raised", "message": f"{type(err).__name__}: {err}"}
    out["task_wall_s"] = time.perf_counter() - started
    return out


def run_batch_task(
    base_raw: dict[str, Any],
    runs: list[dict[str, Any]],
    keep: str,
    plugins: dict[str, list[str]],
    loop: str,
    threads: int,
) -> list[dict[str, Any]]:
    """One batch, on a Ray worker: each of ``runs`` as :func:`run_task` runs it, on
    ``threads`` threads (in this thread if 1), the runs whose scene is the same sharing it
    (:class:`~iiwa_coop.run.batch.SceneCache`); their results, in order."""
    from iiwa_coop.run.batch import SceneCache

    scenes = SceneCache()
    if threads == 1:
        return [run_task(base_raw, run, keep, plugins, loop, scenes) for run in runs]
    with ThreadPoolExecutor(max_workers=threads) as pool:
        done = [pool.submit(run_task, base_raw, run, keep, plugins, loop, scenes) for run in runs]
        return [future.result() for future in done]


def _kept_files(result: RunResult, keep: str) -> dict[str, bytes]:
    """The files of ``runs/<id>/`` that ``keep`` asks for, as bytes (the worker may be on
    another machine than the sweep folder)."""
    if keep == "all" and result.folder is not None:  # keep: all wrote the run folder
        return {
            str(path.relative_to(result.folder)): path.read_bytes()
            for path in sorted(result.folder.rglob("*"))
            if path.is_file()
        }
    if keep == "timeseries":
        buffer = io.BytesIO()
        outputs.save_npz(buffer, result.rollout.series)
        summary = json.dumps(result.metrics, indent=2, allow_nan=True) + "\n"
        return {"timeseries.npz": buffer.getvalue(), "summary.json": summary.encode()}
    return {}


class StopRequests:
    """SIGINT / SIGTERM while a sweep runs: counted, never raised (a result line is never
    cut short). Restores the previous handlers on exit."""

    def __init__(self) -> None:
        self.count, self.signum = 0, 0
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopRequests:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._catch)
        return self

    def _catch(self, signum: int, frame: Any) -> None:
        self.count += 1
        self.signum = self.signum or signum

    def __exit__(self, *exc_info: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, signal.SIG_DFL if handler is None else handler)


@dataclass
class Progress:
    """done / failed / running (at most ``slots``, the CPUs: Ray queues the rest), runs
    per minute and time left: redrawn in place on a terminal (``tty``), else a line every
    30 s (``lines``), or nothing (``off``). The rate and the time left count only the runs
    finished here (not those a resumed sweep had), the time left from their median wall
    time (``walls_s``, learnt from the first runs)."""

    total: int
    mode: str
    done: int = 0
    failed: int = 0
    running: int = 0
    slots: int = 1
    started: float = field(default_factory=time.perf_counter)
    shown: float = 0.0
    walls_s: list[float] = field(default_factory=list)

    def finished(self, line: dict[str, Any]) -> None:
        """Count one result line (its ``task_wall_s`` teaches the time left)."""
        self.done += 1
        self.failed += line["status"] != "completed"
        wall = line.get("task_wall_s")
        if isinstance(wall, int | float):
            self.walls_s.append(float(wall))

    def update(self, force: bool = False) -> None:
        now = time.perf_counter()
        period = 0.5 if self.mode == "tty" else 30.0
        if self.mode == "off":
            return
        if not force and now - self.shown < period:
            return
        self.shown = now
        elapsed_min = (now - self.started) / 60
        here = len(self.walls_s)
        rate = here / elapsed_min if elapsed_min > 0 and here else 0.0
        left_runs = self.total - self.done
        if here and left_runs:
            per_run_min = float(np.median(self.walls_s)) / 60
            left = f"~{per_run_min * left_runs / max(1, min(self.slots, left_runs)):.1f} min left"
        else:
            left = "time left: -" if left_runs else "0 left"
        line = (
            f"{self.done}/{self.total} done, {self.failed} failed, "
            f"{min(self.running, self.slots)} running, {rate:.1f} runs/min, {left}"
        )
        tty = self.mode == "tty"
        sys.stderr.write(("\r" if tty else "") + line + ("\r" if tty and not force else "\n"))
        sys.stderr.flush()


def new_sweep_folder(out_dir: str | os.PathLike, sweep: Sweep) -> Path:
    """``out_dir/<name>-<timestamp>/`` with the resolved ``sweep.yaml`` in it."""
    folder = outputs.new_run_folder(out_dir, sweep.name)
    outputs.write_text(folder / SWEEP_FILE, yaml.safe_dump(resolved(sweep), sort_keys=False))
    (folder / RESULTS).touch()
    return folder


def resolved(sweep: Sweep) -> dict[str, Any]:
    """What ``sweep.yaml`` holds: the sweep file, the base scenario as read, every run."""
    return {
        "sweep": sweep.spec.model_dump(mode="json", exclude_none=True),
        "base_path": str(sweep.base_path),
        "version": __version__,
        "git_commit": _git_commit(sweep.base_path.parent),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "varied_keys": sweep.varied_keys,
        "base_scenario": sweep.base_raw,
        "runs": [run.as_dict() for run in sweep.runs],
    }


def _git_commit(where: Path) -> str | None:
    import subprocess

    for folder in (Path(__file__).resolve().parent, where):
        try:
            proc = subprocess.run(
                ["git", "rev-parse", "HEAD"], cwd=folder, capture_output=True, text=True,
                timeout=10, check=False,
            )  # fmt: skip
        except OSError:
            return None
        if proc.returncode == 0:
            return proc.stdout.strip()
    return None


def load_folder(folder: str | os.PathLike) -> tuple[Sweep, list[dict[str, Any]]]:
    """A sweep folder's Sweep (from its ``sweep.yaml``) and its result lines."""
    path = Path(folder)
    file = path / SWEEP_FILE
    if not file.is_file():
        raise ConfigError("sweep folder", str(folder), f"expected a folder holding {SWEEP_FILE}")
    try:
        stored = yaml.safe_load(file.read_text())
        spec = SweepFile.model_validate(stored["sweep"])
        runs = [Run(r["id"], r["point"], r["seed"], tuple(r["set"])) for r in stored["runs"]]
        sweep = Sweep(
            spec, Path(stored["base_path"]), stored["base_scenario"], runs, stored["varied_keys"]
        )
    except (yaml.YAMLError, KeyError, TypeError, ValueError, RecursionError) as err:
        valid = "expected a sweep.yaml written by iiwa-coop sweep"
        raise ConfigError(str(file), type(err).__name__, valid) from None
    return sweep, read_results(path / RESULTS)


def read_results(path: Path) -> list[dict[str, Any]]:
    """Whole lines only: a last line without its newline (a writer killed mid-line) is
    ignored, and cut off when the file is next appended to."""
    if not path.is_file():
        return []
    text = path.read_text()
    lines = text.split("\n")[:-1] if not text.endswith("\n") else text.splitlines()
    return [_result(path, n, line) for n, line in enumerate(lines, 1) if line.strip()]


def _result(path: Path, number: int, line: str) -> dict[str, Any]:
    """One whole line of ``results.jsonl``: a JSON object with a text ``id`` and ``status``;
    else a ConfigError naming the file and the line."""
    try:
        result = json.loads(line)
    except (ValueError, RecursionError):
        result = None
    if not (
        isinstance(result, dict)
        and isinstance(result.get("id"), str)
        and isinstance(result.get("status"), str)
    ):
        shown = line if len(line) <= 40 else line[:37] + "..."
        valid = (
            "expected a JSON result with 'id' and 'status'; delete the line and --resume runs "
            "its run again"
        )
        raise ConfigError(f"{path} line {number}", shown, valid)
    return result


class ResultsFile:
    """``results.jsonl`` opened for appending: one whole line per write, flushed to disk."""

    def __init__(self, path: Path) -> None:
        size = path.stat().st_size if path.exists() else 0
        text = path.read_bytes() if size else b""
        whole = text.rfind(b"\n") + 1
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        if whole != size:
            os.ftruncate(self._fd, whole)

    def append(self, line: dict[str, Any]) -> None:
        data = (json.dumps(line, allow_nan=True) + "\n").encode()
        with outputs.signals_deferred():
            written = os.write(self._fd, data)
            if written != len(data):
                raise OSError(f"results.jsonl: wrote {written} of {len(data)} bytes")
            os.fsync(self._fd)

    def close(self) -> None:
        os.close(self._fd)


def ray_environment(address: str | None) -> None:
    """Before Ray is first imported (it reads these then): no usage reports; and for a local
    instance, or a cluster on a loopback address, Ray's node address is 127.0.0.1, so that
    every server it starts binds to the loopback interface alone (Ray's own switch for
    single-machine use; otherwise it binds to all interfaces)."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address is None or (address != "auto" and split_address(address)[0] in LOOPBACK):
        os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"


LOOPBACK = ("127.0.0.1", "localhost", "::1")


def split_address(address: str) -> tuple[str, int]:
    """``HOST:PORT`` or ``[IPV6]:PORT`` as (host, port); ConfigError naming ``--address``."""
    host, sep, port = address.rpartition(":")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    valid = "expected auto, HOST:PORT or [IPV6]:PORT, e.g. 127.0.0.1:6379 or [::1]:6379"
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError("--address", address, valid)
    if ":" in host and not address.startswith("["):
        raise ConfigError("--address", address, valid + " (brackets around an IPv6 address)")
    return host, int(port)


def start_ray(workers: int | None, address: str | None) -> None:
    """Start a local Ray instance (no address) with ``workers`` CPUs, or join a cluster."""
    import ray

    kwargs: dict[str, Any] = {"log_to_driver": False, "logging_level": "warning"}
    if address is not None and address != "auto":
        _probe(address)  # Ray itself retries an unreachable address for minutes
    try:
        if address is None:  # "local": a new instance, even if a cluster runs here
            cpus = workers or os.cpu_count()
            ray.init(address="local", num_cpus=cpus, include_dashboard=False, **kwargs)
        else:
            ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as err:
        reason = (str(err).strip().splitlines() or [type(err).__name__])[0].split(". ")[0]
        raise ConfigError(
            "--address", address, f"expected a running Ray cluster, e.g. from `ray start "
            f"--head` ({reason[:120]})",
        ) from None  # fmt: skip


def _probe(address: str, timeout_s: float = 5.0) -> None:
    """Something accepts connections at HOST:PORT (a ConfigError at once if not)."""
    host, port = split_address(address)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return
    except (OSError, ValueError) as err:
        reason = err.strerror if isinstance(err, OSError) and err.strerror else "bad port"
        valid = f"expected a running Ray cluster's HOST:PORT (`ray start --head`; {reason})"
        raise ConfigError("--address", address, valid) from None


def execute(
    sweep: Sweep,
    folder: Path,
    done: set[str],
    grace_s: float = 30.0,
    show: bool = True,
    batch: int | None = None,
) -> int:
    """Run every run of ``sweep`` not in ``done`` on the Ray instance this process is
    connected to, in batches of ``batch`` runs (default: chosen, see
    :mod:`iiwa_coop.sweep.batches`), appending to ``folder/results.jsonl``. Returns the exit
    code: 0 when every run has its line, 130 / 143 when SIGINT / SIGTERM stopped it, 1 when
    runs were interrupted on their workers (a stop from outside: no line, ``--resume`` runs
    them)."""
    import ray

    task = ray.remote(max_retries=1, retry_exceptions=False)(run_batch_task)
    base_ref = ray.put(sweep.base_raw)
    policy = plugin_policy()  # what the workers may import: what this process may
    todo = [run for run in sweep.runs if run.id not in done]
    loop = _loop_for(sweep, len(todo))
    slots = max(1, int(ray.cluster_resources().get("CPU", 1)))
    size, threads = _batching(sweep, len(todo), slots, batch)
    queue = deque(plan_batches(todo, size))
    window = max(2, 2 * (slots // threads))
    mode = ("tty" if sys.stderr.isatty() else "lines") if show else "off"
    if show and todo:
        print(f"{len(queue)} Ray tasks of up to {size} runs, one CPU each")
    progress = Progress(len(sweep.runs), mode, done=len(done), slots=slots)
    results = ResultsFile(folder / RESULTS)
    pending: dict[Any, tuple[list[Run], float]] = {}
    try:
        with StopRequests() as stop:
            deadline = None
            while True:
                while not stop.count and queue and len(pending) < window:
                    runs = queue.popleft()
                    ref = task.options(name=_task_name(runs), num_cpus=threads).remote(
                        base_ref, [run.as_dict() for run in runs], sweep.spec.keep, policy,
                        loop, min(threads, len(runs)),
                    )  # fmt: skip
                    pending[ref] = (runs, time.perf_counter())
                if not pending:
                    break
                if stop.count and deadline is None:
                    deadline = time.perf_counter() + grace_s
                if deadline is not None and (stop.count > 1 or time.perf_counter() > deadline):
                    for ref in pending:
                        ray.cancel(ref, force=True)
                    break
                progress.running = sum(len(runs) for runs, _ in pending.values())
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
                for ref in ready:
                    runs, submitted = pending.pop(ref)
                    outs = _batch_outs(ref, runs, queue, stopping=bool(stop.count))
                    for run, out in zip(runs, outs, strict=False):  # none: not run
                        line = _result_line(sweep, run, out, submitted)
                        if line["status"] in RECORDED:  # else: left to resume
                            _keep(folder, run, line.pop("files", {}))
                            results.append(line)
                            progress.finished(line)
                progress.update()
            progress.running = 0
            progress.update(force=True)
            signum = stop.signum
    finally:
        results.close()
    if signum:
        return EXIT_SIGTERM if signum == signal.SIGTERM else EXIT_SIGINT
    missing = len(sweep.runs) - progress.done
    if missing:  # runs stopped from outside the sweep (a worker's SIGTERM): resume them
        print(f"error: {missing} runs were interrupted on their workers; resume", file=sys.stderr)
        return EXIT_INCOMPLETE
    return EXIT_DONE


def _batching(sweep: Sweep, n_runs: int, slots: int, batch: int | None) -> tuple[int, int]:
    """The batch size K (``batch``, else :func:`~iiwa_coop.sweep.batches.batch_size`) and
    the threads (and Ray CPUs) of a task: one, :data:`~iiwa_coop.sweep.batches.TASK_THREADS`
    says why."""
    if batch is None:
        run_cost_s = estimate_cost_s(sweep) / max(1, len(sweep.runs))
        batch = batch_size(n_runs, slots // TASK_THREADS, TASK_THREADS, run_cost_s)
    return batch, TASK_THREADS


def _task_name(runs: list[Run]) -> str:
    """What ``ps`` shows for the task's worker: ``iiwa-coop run <id>`` for a single run,
    ``iiwa-coop batch <first id>..<last id> (K runs)`` for a batch."""
    if len(runs) == 1:
        return f"iiwa-coop run {runs[0].id}"
    return f"iiwa-coop batch {runs[0].id}..{runs[-1].id} ({len(runs)} runs)"


def _batch_outs(
    ref: Any, runs: list[Run], queue: deque[list[Run]], stopping: bool
) -> list[dict[str, Any]]:
    """The results of a finished task, one per run; none for a task cancelled by a stop.
    A task whose worker died twice (SIGKILL, out of memory) or whose node was lost: its
    run is ``lost``; a batch of several goes back to the front of the ``queue`` as one
    task per run (none when ``stopping``: resume runs them)."""
    import ray
    from ray.exceptions import RayError, TaskCancelledError

    try:
        return ray.get(ref)
    except TaskCancelledError:
        return []
    except RayError as err:
        if len(runs) > 1:
            if not stopping:
                queue.extendleft([run] for run in reversed(runs))
            return []
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        return [{"status": "lost", "message": f"{type(err).__name__}: {first}"[:500]}]


def _loop_for(sweep: Sweep, n_runs: int) -> str:
    """``compiled`` where ``n_runs`` runs of the base scenario's length win back the
    compiled loop's compile (:data:`~iiwa_coop.run.compiled.COMPILE_PAYS_PERIODS`, once per
    worker where numba's cache lacks it), else ``auto``."""
    from iiwa_coop.run.compiled import COMPILE_PAYS_PERIODS

    try:
        base = scenario_of(sweep.base_raw, [])[0]
    except ConfigError:  # a base that only its runs' overrides complete
        return "auto"
    periods = n_runs * round(base.duration / base.control_dt)
    return "compiled" if periods >= COMPILE_PAYS_PERIODS else "auto"


def _result_line(sweep: Sweep, run: Run, out: dict[str, Any], submitted: float) -> dict[str, Any]:
    """The results line of a run, from its task's result ``out`` (``sweep_wall_s``: since
    its task was submitted)."""
    base = {"id": run.id, "overrides": run.point, "seed": run.seed, "set": list(run.overrides)}
    line = base | {"status": out["status"], "message": out.get("message", "")}
    metrics = out.get("metrics", {})
    line["success"] = out["status"] == "completed" and sweep.success(metrics)
    line |= {"host": out.get("host"), "pid": out.get("pid"), "task_wall_s": out.get("task_wall_s")}
    line["sweep_wall_s"] = time.perf_counter() - submitted
    line["simulate_s"] = metrics.get("wall_time_s")
    line["metrics"] = metrics
    line["warnings"] = out.get("warnings", [])
    line["files"] = out.get("files", {})
    return line


def _keep(folder: Path, run: Run, files: dict[str, bytes]) -> None:
    if not files:
        return
    target = folder / "runs" / run.id
    for relative, data in files.items():
        path = target / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        partial = path.with_name(f".{path.name}.part")
        partial.write_bytes(data)
        os.replace(partial, path)  # a reader sees the whole file or none
