"""One run end to end: scenario in; Rollout, metrics, figures, video and report out.

The data flows one way: the scenario's cost is checked,
:func:`~iiwa_coop.run.assemble.assemble` makes the run's plan (the scene built once, its
camera checked), :func:`~iiwa_coop.run.sim.simulate` runs it, and the results layer writes
what it recorded.

The run folder's life: everything that can be checked before the simulation is checked
first (the scenario, its cost, the plan: the compiled scene and its camera, the controller
or plug-in team), and only then is the folder made, so bad input never leaves one.
``summary.json`` is written first (``status: running``, with the pid and host of the
process), then ``scenario.yaml``, the time series, and ``summary.json`` again, last, with
the final status and ``outputs``: the files the folder holds. The final status is the one
the CLI's exit code says: ``completed`` (0), ``diverged`` or ``failed`` (1: an error while
writing, e.g. a full disk), ``interrupted`` (130 / 143, also during figures or video).
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from iiwa_coop.config import Scenario, load_scenario, scenario_to_yaml
from iiwa_coop.config.checks import check_cost
from iiwa_coop.errors import Terminated, UsageError
from iiwa_coop.results import outputs
from iiwa_coop.results.metrics import summarize
from iiwa_coop.results.plots import graph_figures, make_figures
from iiwa_coop.results.render import check_camera, render_video
from iiwa_coop.results.report import write_report
from iiwa_coop.results.rerun import RECORDING_FILE, RunData, import_rerun, write_run_recording
from iiwa_coop.results.rollout import Rollout
from iiwa_coop.run.assemble import assemble, build_scene_checked
from iiwa_coop.run.compiled import COMPILE_PAYS_PERIODS, all_finite, run_periods
from iiwa_coop.run.sim import simulate
from iiwa_coop.world.scene import Scene

MIN_MOTION_FRACTION = 0.01  # below this share of the commanded path, the payload "did not move"


@dataclass
class RunResult:
    rollout: Rollout
    metrics: dict[str, Any]
    folder: Path | None
    warnings: list[str]
    video: Path | None = None


COMPILE_NOTE = "compiling the controller (first run only, about 25 s)"
"""What a run says while numba compiles the controller into an empty cache."""
LOOP_COMPILE_NOTE = "compiling the compiled run loop (once, about 10 s)"
"""What a long run says while numba compiles the compiled loop (:mod:`iiwa_coop.run.compiled`)."""


def compile_pending(kernel: Any = all_finite) -> bool:
    """Whether numba's cache (``__pycache__`` or ``NUMBA_CACHE_DIR``) holds nothing of
    ``kernel``: by default :func:`~iiwa_coop.run.compiled.all_finite`, which every run
    compiles with the controller, so that the first control period compiles the controller
    (25 to 70 s on a fresh tree); False if numba's cache cannot be read."""
    try:
        return not kernel._cache._cache_file._load_index()
    except (AttributeError, OSError, ValueError, EOFError):
        return False


def compile_note(s: Scenario) -> str | None:
    """What a run of ``s`` compiles before its periods go on, to be said while it does:
    the controller on a cold cache (:data:`COMPILE_NOTE`), else the compiled run loop where
    the run is long enough to compile it (:func:`~iiwa_coop.run.compiled.compile_pays`)
    and the cache holds none of it; None if nothing."""
    if compile_pending():
        return COMPILE_NOTE
    long_enough = round(s.duration / s.control_dt) >= COMPILE_PAYS_PERIODS
    covered = s.controller.method in ("rnn", "no_feedback") and not s.faults
    if long_enough and covered and compile_pending(run_periods):
        return LOOP_COMPILE_NOTE
    return None


def prepare_scene(s: Scenario) -> Scene:
    """The compiled scene, with ``output.camera`` checked in it (ConfigError)."""
    scene = build_scene_checked(s)
    if s.output.video:
        check_camera(scene.model, s.output.camera)
    return scene


def run_scenario(
    scenario: str | os.PathLike | Scenario,
    overrides: Sequence[str] = (),
    write: bool = True,
    progress: Callable[[float, float], None] | None = None,
    warnings: Sequence[str] = (),
    force: bool = False,
    loop: str = "auto",
    prepare: Callable[[Scenario], Scene] = prepare_scene,
    clearance_series: bool = True,
) -> RunResult:
    """Run a scenario (a YAML path or a parsed Scenario) and return what it recorded.

    Bad input (ConfigError; also a cost past the limits of
    :func:`~iiwa_coop.config.checks.check_cost` unless ``force``) is raised before any
    folder exists, as is a stop while the plan is assembled (KeyboardInterrupt, or
    :class:`~iiwa_coop.errors.Terminated`). With ``write``, the run folder is written as the
    module says; unless the run was interrupted, the figures, the video and ``report.md`` as
    ``output`` asks, and the time they took (``plots_s``, ``video_s``, ``total_s``) in the
    last summary.json.
    ``warnings``: those found when a parsed Scenario was loaded, for the report; ``loop``:
    the simulation loop (:class:`~iiwa_coop.run.sim.Simulation`); ``prepare``: how the
    run's scene is made (:func:`prepare_scene`; a batch passes
    :meth:`~iiwa_coop.run.batch.SceneCache.prepare`, which shares it between runs);
    ``clearance_series``: as :func:`~iiwa_coop.run.sim.simulate` takes it (without it,
    ``write`` is refused: the figures and the time series need it).
    """
    if write and not clearance_series:
        raise UsageError("run_scenario(clearance_series=...)", "False", "True when writing")
    started = time.perf_counter()
    warnings = list(warnings)
    if not isinstance(scenario, Scenario):
        scenario, warnings = load_scenario(scenario, list(overrides))
    if not force:
        check_cost(scenario)
    if scenario.output.rerun and write:
        import_rerun()  # EnvironmentProblem, with the install line, before any folder
    plan = assemble(scenario, scene=prepare(scenario))
    folder = outputs.new_run_folder(scenario.output.dir, scenario.name) if write else None
    try:  # a stop that no hold below catches (between two of them) is the folder's status
        if folder is not None:
            _start_folder(folder, scenario)
        if progress is not None:
            progress(0.0, 0.0)  # the run has begun: every check has passed, its folder exists
        rollout = simulate(plan, progress=progress, loop=loop, clearance_series=clearance_series)
        with outputs.signals_deferred() as held:  # from the loop's end: a stop keeps the data
            _pause_after_loop(held)
            rollout.warnings = warnings + rollout.warnings + motion_warnings(rollout)
            metrics = summarize(rollout) | {"plots_s": None, "video_s": None}
            metrics["total_s"] = time.perf_counter() - started
            rollout.warnings += window_warnings(metrics)
            result = RunResult(rollout, metrics, folder, rollout.warnings)
            if folder is not None:
                _write_folder(result, started, held)
    except KeyboardInterrupt as err:
        if folder is not None:
            _mark_folder_interrupted(folder, scenario, err)
        raise
    return result


PAUSE_AFTER_LOOP_ENV = "IIWA_COOP_PAUSE_AFTER_LOOP_S"


def _pause_after_loop(held: outputs.DeferredSignals) -> None:
    """For the tests of a stop between the simulation loop and the run folder: with
    ``IIWA_COOP_PAUSE_AFTER_LOOP_S`` set, say so on stderr and wait there that many
    seconds at most, or until a signal is held."""
    wait_s = float(os.environ.get(PAUSE_AFTER_LOOP_ENV) or 0.0)
    if wait_s <= 0.0:
        return
    print(f"paused after the simulation loop ({PAUSE_AFTER_LOOP_ENV})", file=sys.stderr, flush=True)
    deadline = time.monotonic() + wait_s
    while not held.pending and time.monotonic() < deadline:
        time.sleep(0.01)


def _start_folder(folder: Path, s: Scenario) -> None:
    """summary.json (running), then scenario.yaml."""
    outputs.write_json(folder / "summary.json", _running_summary(s))
    outputs.write_text(folder / "scenario.yaml", scenario_to_yaml(s))


def _mark_folder_interrupted(folder: Path, s: Scenario, err: KeyboardInterrupt) -> None:
    """summary.json for a stop that no hold caught: as the run begins (before the loop holds
    the signals), or in the few instructions between two holds; no row is kept."""
    stop = "SIGTERM" if isinstance(err, Terminated) else "SIGINT"
    files = sorted({"summary.json", *_files_in(folder)})
    summary = _running_summary(s) | {
        "status": "interrupted",
        "message": f"interrupted by {stop} before the run",
        "outputs": files,
    }
    with outputs.signals_deferred():
        outputs.write_json(folder / "summary.json", summary)


def _running_summary(s: Scenario) -> dict[str, Any]:
    return {
        "scenario": s.name,
        "status": "running",
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "outputs": ["scenario.yaml", "summary.json"],
    }


def _write_folder(result: RunResult, started: float, held: outputs.DeferredSignals) -> None:
    """The time series, the views, and summary.json last, whatever stops them (``total_s``:
    the wall seconds since ``started``, a perf_counter reading). ``held``: the stops held
    since the loop ended; one there skips the views and is the run's status, as is one
    while the folder is written; one after the status is decided is dropped (the run's
    status is on disk)."""
    folder, rollout = result.folder, result.rollout
    assert folder is not None
    if held.pending:
        when = "after the simulation loop, before the run folder was written"
        _mark_interrupted(rollout, _signal_error(held.pending), when)
    stops = _Stops()
    try:
        with stops:
            outputs.write_npz(folder / "timeseries.npz", rollout.series)
            _write_summary(result, "running")  # the metrics on disk before the slow views
            if rollout.scene is not None and rollout.status != "interrupted":
                result.video = _write_views(folder, rollout.scene, rollout, result.metrics)
    except KeyboardInterrupt as err:
        _mark_interrupted(rollout, err, "while the run folder was written")
    except Exception as err:
        # After a stop was caught, an error is that stop, turned by a library into one of
        # its own (ctypes raises ArgumentError("argument 2: KeyboardInterrupt: "), unchained,
        # when the signal lands while it converts a call's arguments): the status below.
        if not stops.caught:
            if not isinstance(err, OSError | MemoryError):
                raise
            rollout.status = "failed"
            rollout.message = f"writing the run folder: {_describe(err)}"
    if stops.caught and rollout.status != "interrupted":  # one a library swallowed
        _mark_interrupted(rollout, _signal_error(stops.caught), "while the run folder was written")
    if held.pending and rollout.status != "interrupted":  # one between the two
        _mark_interrupted(rollout, _signal_error(held.pending), "while the run folder was written")
    result.metrics["status"] = rollout.status
    result.metrics["total_s"] = time.perf_counter() - started
    if rollout.message:
        result.metrics["message"] = rollout.message
    with outputs.signals_deferred():
        _write_summary(result)
    held.pending = 0


def _describe(err: BaseException) -> str:
    if isinstance(err, OSError):
        where = f"{Path(err.filename).name}: " if err.filename else ""
        return where + outputs.describe_os_error(err)
    return "out of memory (MemoryError)"


def _write_summary(result: RunResult, status: str | None = None) -> None:
    """summary.json with the metrics, ``outputs`` and ``status`` (default: the final one)."""
    assert result.folder is not None
    files = sorted({"summary.json", *_files_in(result.folder)}, key=lambda p: (p.count("/"), p))
    summary = result.metrics | {"outputs": files} | ({"status": status} if status else {})
    outputs.write_json(result.folder / "summary.json", summary)


def _files_in(folder: Path) -> list[str]:
    return [
        str(p.relative_to(folder))
        for p in folder.rglob("*")
        if p.is_file() and not p.name.startswith(".")
    ]


def _mark_interrupted(rollout: Rollout, err: KeyboardInterrupt, when: str) -> None:
    rollout.status = "interrupted"
    rollout.stop_signal = "SIGTERM" if isinstance(err, Terminated) else "SIGINT"
    rollout.message = f"interrupted by {rollout.stop_signal} {when}"


def _signal_error(signum: int) -> KeyboardInterrupt:
    return Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


class _Stops:
    """SIGINT / SIGTERM while the folder is written: remembered, then raised as the CLI's
    handlers would (KeyboardInterrupt / Terminated). A library that swallows the exception
    (one raised inside a weakref callback or ``__del__``, which Python reports as
    "Exception ignored") cannot hide the stop: ``caught`` keeps it, and that report is not
    printed, since the stop is recorded in the summary instead."""

    def __init__(self) -> None:
        self.caught = 0
        self._previous: dict[int, Any] = {}
        self._previous_unraisable: Callable[[Any], object] | None = None

    def __enter__(self) -> _Stops:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                if signal.getsignal(sig) not in (signal.SIG_IGN, signal.SIG_DFL):
                    self._previous[sig] = signal.signal(sig, self._catch)
        if self._previous:
            self._previous_unraisable = sys.unraisablehook
            sys.unraisablehook = self._unraisable
        return self

    def _catch(self, signum: int, frame: Any) -> None:
        self.caught = self.caught or signum
        raise _signal_error(signum)

    def _unraisable(self, unraisable: Any) -> None:
        if self.caught and isinstance(unraisable.exc_value, KeyboardInterrupt):
            return  # our own stop, swallowed by a callback: ``caught`` has it
        assert self._previous_unraisable is not None
        self._previous_unraisable(unraisable)

    def __exit__(self, *exc_info: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        if self._previous_unraisable is not None:
            sys.unraisablehook = self._previous_unraisable


def motion_warnings(rollout: Rollout) -> list[str]:
    """A run whose payload (the flanges' mean, in kinematic mode) moved less than
    MIN_MOTION_FRACTION of the commanded path: the arms did not follow."""
    series = rollout.series
    if rollout.status != "completed" or len(series.get("t", ())) < 2:
        return []
    moved_pos = series["payload_pos"] if "payload_pos" in series else series["ee_pos"].mean(1)
    commanded = float(np.linalg.norm(np.diff(series["r_d"], axis=0), axis=1).sum())
    moved = float(np.linalg.norm(np.diff(moved_pos, axis=0), axis=1).sum())
    if commanded <= 0.0 or moved >= MIN_MOTION_FRACTION * commanded:
        return []
    return [
        f"the payload moved {moved:.3g} m along a commanded path of {commanded:.3g} m "
        f"({100 * moved / commanded:.2g} %, under {100 * MIN_MOTION_FRACTION:g} %): the arms "
        "did not carry it; check payload.mass, arms.actuator_kv and the faults"
    ]


def window_warnings(metrics: dict[str, Any]) -> list[str]:
    window = metrics.get("metrics_window_s")
    if window is None or window[0] >= metrics["settle_time_s"] - 1e-12:
        return []
    return [
        f"no recorded period after settle_time ({metrics['settle_time_s']:g} s): the "
        f"steady-state metrics cover the whole run, {window[0]:g} s to {window[1]:g} s"
    ]


def _write_views(
    folder: Path, scene: Scene, rollout: Rollout, metrics: dict[str, Any]
) -> Path | None:
    """Figures, video and report.md; a missing GL context costs only the video. Puts the
    wall seconds they took into ``metrics`` (``plots_s``, ``video_s``)."""
    s = rollout.scenario
    video = None
    if s.output.video and rollout.series:
        started = time.perf_counter()
        video, reason = render_video(rollout, scene, folder / "video.mp4")
        metrics["video_s"] = time.perf_counter() - started
        if reason:
            rollout.warnings.append(reason)
    figures: dict[str, Path] = {}
    graphs: list[Path] = []
    started = time.perf_counter()
    if s.output.plots and rollout.series:
        figures = make_figures(rollout, folder / "figures")
    if s.output.plots and rollout.schedule is not None:
        extra = s.output.figure_format
        graphs = [p for p, _ in graph_figures(rollout.schedule, folder / "figures", extra)]
    if s.output.plots:
        metrics["plots_s"] = time.perf_counter() - started
    if s.output.rerun and rollout.series and rollout.schedule is not None:
        started = time.perf_counter()
        run = RunData(folder.name, s, rollout.series, metrics)
        write_run_recording(folder / RECORDING_FILE, run, scene, rollout.schedule)
        metrics["rerun_s"] = time.perf_counter() - started
    write_report(folder, s, metrics, figures, graphs, video, rollout.warnings)
    return video
