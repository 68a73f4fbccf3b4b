"""Hostile and careless input (23 cases from a review), and the run folder's life.

Each case runs through the command line, in a subprocess where the case is about the
process (exit code, stderr, signals, encodings, umask), and checks the exit code, that
stderr holds one ``error:`` line (no traceback, under 300 characters) and what is on disk.
"""

from __future__ import annotations

import ctypes
import errno
import json
import math
import os
import resource
import signal
import stat
import subprocess
import sys
import time
import weakref
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import yaml

from iiwa_coop import cli
from iiwa_coop.cli import main
from iiwa_coop.config import load_scenario
from iiwa_coop.config.checks import check_cost, estimate_cost
from iiwa_coop.errors import ConfigError, Terminated, short_repr
from iiwa_coop.run import runner
from tests.conftest import HANG_S, stderr_rest, stderr_until, wait_until

ROOT = Path(__file__).resolve().parents[1]
CIRCLE10 = ROOT / "scenarios" / "circle10.yaml"
QUICK = ["--set", "mode=kinematic", "--set", "duration=0.05"]
NO_VIEWS = ["--set", "output.video=false", "--set", "output.plots=false"]


def _cli(*args: str, cwd: Path | None = None, timeout: float = HANG_S, **env: str):
    """``iiwa-coop ARGS`` in a fresh interpreter: (exit code, stdout, stderr)."""
    proc = subprocess.run(
        [sys.executable, "-m", "iiwa_coop.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env={**os.environ, "MUJOCO_GL": "egl", **env},
    )
    return proc.returncode, proc.stdout, proc.stderr


def _one_error(stderr: str) -> str:
    """The one ``error:`` line of stderr (warnings may come before it); no traceback."""
    assert "Traceback" not in stderr and "Exception ignored" not in stderr, stderr
    errors = [line for line in stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, stderr
    assert len(errors[0]) < 300, errors[0]
    assert all(len(line) < 400 for line in stderr.splitlines()), stderr
    return errors[0]


def _refused(*args: str, cwd: Path | None = None, timeout: float = HANG_S, **env: str) -> str:
    rc, _, err = _cli(*args, cwd=cwd, timeout=timeout, **env)
    assert rc == 2, err
    return _one_error(err)


def _scenario(tmp_path: Path, text: str, name: str = "s.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _circle10_with(**changes) -> str:
    raw = yaml.safe_load(CIRCLE10.read_text())
    for key, value in changes.items():
        node = raw
        *parents, last = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    return yaml.safe_dump(raw)


def _folders(base: Path) -> list[Path]:
    return sorted(p for p in base.glob("*") if p.is_dir()) if base.exists() else []


def _only_folder(base: Path) -> Path:
    (folder,) = _folders(base)
    return folder


def _summary(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text())


# ------------------------------------------------------------------ 1-3: unbounded parsing

BOMB = """name: bomb
a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]
b: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]
c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]
d: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c]
e: &e [*d, *d, *d, *d, *d, *d, *d, *d, *d]
f: &f [*e, *e, *e, *e, *e, *e, *e, *e, *e]
g: &g [*f, *f, *f, *f, *f, *f, *f, *f, *f]
h: &h [*g, *g, *g, *g, *g, *g, *g, *g, *g]
i: &i [*h, *h, *h, *h, *h, *h, *h, *h, *h]
"""


def _children_cpu_s() -> float:
    """CPU seconds of the ended subprocesses of this process so far (user + system)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


@pytest.mark.e2e
def test_case01_alias_bomb_is_refused_at_once(tmp_path):
    started = _children_cpu_s()
    line = _refused("validate", str(_scenario(tmp_path, BOMB)))
    assert "alias" in line and "line 3" in line
    line = _refused("validate", str(CIRCLE10), "--set", "controller.k=[&a [1, 2, 3], *a, *a]")
    assert line.startswith("error: --set controller.k") and "alias" in line
    assert _children_cpu_s() - started < 30  # two interpreters' CPU s; was > 60 s and 1.7 GB


@pytest.mark.e2e
def test_case02_large_file_is_refused_before_it_is_read(tmp_path):
    big = _scenario(tmp_path, "name: big\n# " + "x" * 5_000_000 + "\n")
    line = _refused("validate", str(big))
    assert "1048576 bytes (1 MiB)" in line and "5000013 bytes" in line


@pytest.mark.e2e
def test_case03_deep_nesting_is_refused(tmp_path):
    line = _refused("validate", str(_scenario(tmp_path, "name: " + "[" * 900 + "\n")))
    assert "at most 32 levels" in line
    line = _refused("validate", str(CIRCLE10), "--set", "controller.k=" + "[" * 900)
    assert "--set controller.k" in line and "at most 32 levels" in line


def test_an_echoed_value_is_cut_short_whatever_it_holds():
    nested: list = []
    for _ in range(900):
        nested = [nested, "x" * 10_000]
    message = str(ConfigError("name", nested, "expected a name"))
    assert len(message) < 80 + len("name: got ; expected a name") + 1
    assert "..." in short_repr("y" * 10**6) and len(short_repr("y" * 10**6)) <= 80


# ----------------------------------------------------------------------- 4-5: cost at load


@pytest.mark.e2e
@pytest.mark.parametrize(
    ("sets", "words"),
    [
        (["duration=1e9"], "physics steps"),
        (["timestep=1e-9", "control_dt=1e-9"], "physics steps"),
        (["timestep=1e-9"], "physics steps"),
        (["controller.rnn_step=1e-12"], "RNN"),
    ],
)
def test_case04_05_a_run_past_the_cost_limits_is_refused_with_the_estimate(sets, words):
    args = [a for s in sets for a in ("--set", s)]
    for command in ("validate", "run"):
        line = _refused(command, str(CIRCLE10), *args)
        assert "--force" in line and "expected at most" in line
    s, _ = load_scenario(CIRCLE10, sets)
    with pytest.raises(ConfigError, match=words.split()[0]):
        check_cost(s)


@pytest.mark.e2e
def test_case04_force_lets_it_through_and_validate_prints_the_estimates():
    rc, out, err = _cli("validate", str(CIRCLE10), "--set", "timestep=1e-9", "--force")
    assert rc == 0, err
    assert "cost: 1e+10 physics steps, 1e+04 control periods" in out


@pytest.mark.slow  # every run of every shipped sweep: 2164 scenarios, 16 CPU s
def test_no_shipped_scenario_or_sweep_passes_a_cost_limit():
    from iiwa_coop.sweep.spec import load_sweep

    for path in sorted((ROOT / "scenarios").glob("*.yaml")):
        check_cost(load_scenario(path)[0])
    for path in sorted((ROOT / "sweeps").glob("*.yaml")):
        sweep = load_sweep(path)
        for run in sweep.runs:
            check_cost(load_scenario(sweep.base_path, list(run.overrides))[0])


def test_the_recorder_estimate_covers_what_a_run_records():
    for sets in (["mode=kinematic"], [], ["output.record_every=3"]):
        s, _ = load_scenario(CIRCLE10, [*sets, "duration=0.05"])
        result = runner.run_scenario(s, write=False)
        recorded = sum(a.nbytes for a in result.rollout.series.values())
        cost = estimate_cost(s)
        assert cost["recorded_rows"] == len(result.rollout.series["t"])
        assert recorded <= cost["recorder_bytes"] <= 2 * recorded


def test_case05_a_long_run_off_a_terminal_prints_progress_lines(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(cli, "PROGRESS_EVERY_S", 0.02)  # a warm 1.5 s kinematic run takes ~0.3 s
    args = ["run", str(CIRCLE10), "--set", "mode=kinematic", "--set", "duration=1.5", *NO_VIEWS]
    assert main([*args, "--set", f"output.dir={tmp_path / 'a'}"]) == 0
    lines = [x for x in capsys.readouterr().err.splitlines() if x.startswith("progress:")]
    assert len(lines) >= 2 and lines[0].endswith(" s wall")
    ends = [x for x in lines if x.startswith("progress: 1.5/1.5 s simulated in ")]
    assert len(ends) == 1 and ends[0].endswith("; writing the run folder (summary and time series)")
    assert main([*args, "--set", f"output.dir={tmp_path / 'b'}", "--quiet"]) == 0
    assert "progress:" not in capsys.readouterr().err


def test_case05_no_progress_line_comes_after_the_run(monkeypatch, capsys):
    """The heartbeat of a run off a terminal has ended once its progress is stopped: no
    line of it lands in what comes next (it did, in a quiet run after a loud one)."""
    monkeypatch.setattr(cli, "PROGRESS_EVERY_S", 0.002)
    progress = cli._Progress(1.0, terminal=False, quiet=False)
    progress(1.0, 0.5)  # the run's end: the heartbeat repeats "writing the run folder"
    time.sleep(0.05)
    progress.stop()
    assert not progress._beat.is_alive()
    assert "writing the run folder" in capsys.readouterr().err
    time.sleep(0.05)
    assert capsys.readouterr().err == ""


# -------------------------------------------------------------- 6-10: one line, no traceback


@pytest.mark.e2e
def test_case06_a_top_level_integer_key(tmp_path):
    line = _refused("validate", str(_scenario(tmp_path, "12: 1\n")))
    assert "line 1" in line and "got 12" in line and "text key" in line


@pytest.mark.e2e
def test_case07_long_folder_names_name_their_key(tmp_path):
    line = _refused("run", str(CIRCLE10), "--set", f"output.dir={tmp_path / ('d' * 300)}")
    assert line.startswith("error: output.dir:") and "255 bytes" in line
    line = _refused("run", str(CIRCLE10), "--set", "name=" + "n" * 300, cwd=tmp_path)
    assert line.startswith("error: name:") and "timestamp" in line
    assert not (tmp_path / "runs").exists()


@pytest.mark.e2e
def test_case08_an_ascii_stdout_gets_the_path_escaped(tmp_path):
    xml = tmp_path / "scène.xml"
    rc, out, err = _cli(
        "scene", str(CIRCLE10), "--xml", str(xml), PYTHONIOENCODING="ascii", LC_ALL="C"
    )
    assert rc == 0 and "Traceback" not in err, err
    assert xml.read_text().startswith("<mujoco") and "sc\\xe8ne.xml" in out


@pytest.mark.e2e
def test_case09_stdout_on_a_full_device(tmp_path):
    with open("/dev/full", "w") as full:
        proc = subprocess.run(
            [sys.executable, "-m", "iiwa_coop.cli", "run", str(CIRCLE10), *QUICK, *NO_VIEWS,
             "--set", f"output.dir={tmp_path}"],
            stdout=full, stderr=subprocess.PIPE, text=True, timeout=HANG_S,
        )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr
    (warning,) = [x for x in proc.stderr.splitlines() if x.startswith("warning: standard")]
    assert "No space left on device (ENOSPC)" in warning
    assert _summary(_only_folder(tmp_path))["status"] == "completed"


def _raised_while_stopping(err: Exception, stop: KeyboardInterrupt) -> Exception:
    """``err`` as a library raises it while a stop unwinds: its __context__ is the stop."""
    err.__context__ = stop
    return err


@pytest.mark.parametrize(
    ("err", "code", "words"),
    [
        (RecursionError("maximum recursion depth exceeded"), 2, "nested too deeply"),
        (MemoryError(), 1, "out of memory"),
        (OSError(errno.ENAMETOOLONG, "File name too long", "x" * 400), 2, "ENAMETOOLONG"),
        (OSError(errno.ENOSPC, "No space left on device", "/r/timeseries.npz"), 1, "ENOSPC"),
        (OSError(errno.ENOSPC, "No space left on device"), 1, "writing the output"),
        (OSError(errno.EACCES, "Permission denied", "/root/x"), 2, "EACCES"),
        (OSError(errno.EIO, "Input/output error", "/r/a"), 1, "EIO"),
        (UnicodeEncodeError("ascii", "é", 0, 1, "ordinal not in range"), 2, "encoded"),
        (UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte"), 2, "decoded"),
        (KeyboardInterrupt(), 130, "interrupted"),
        (
            _raised_while_stopping(ImportError("cannot import name 'x'"), KeyboardInterrupt()),
            130,
            "interrupted",
        ),
        (_raised_while_stopping(RuntimeError("cleanup failed"), Terminated()), 143, "interrupted"),
        (ValueError("a bug\nover lines " + "z" * 500), 70, "internal error"),
    ],
)
def test_case10_the_top_level_handler_maps_every_error(monkeypatch, capsys, err, code, words):
    def fail(args):
        raise err

    monkeypatch.setattr(cli, "_cmd_validate", fail)
    assert main(["validate", str(CIRCLE10)]) == code
    stderr = capsys.readouterr().err
    assert stderr.count("\n") == 1 and len(stderr.rstrip()) < 300 and words in stderr, stderr


def _sigint_during(monkeypatch, tmp_path, target: str, then: str) -> tuple[int, Path]:
    """A run whose figures are interrupted by a real SIGINT, which the library in the way
    then lets go (``raise``), swallows (``swallow``, as inside a weakref callback) or turns
    into an error of its own (``ctypes``: the ArgumentError, unchained, that ctypes raises
    when the signal lands while it converts a call's arguments)."""
    real = getattr(runner, target)

    def interrupted(*args, **kwargs):
        out = real(*args, **kwargs)
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
        except KeyboardInterrupt:
            if then == "raise":
                raise
            if then == "ctypes":
                raise ctypes.ArgumentError("argument 2: KeyboardInterrupt: ") from None
        return out

    monkeypatch.setattr(runner, target, interrupted)
    args = ["run", str(CIRCLE10), *QUICK, "--quiet", "--set", "output.video=false"]
    return main([*args, "--set", f"output.dir={tmp_path}"]), _only_folder(tmp_path)


@pytest.mark.e2e
@pytest.mark.parametrize("then", ["raise", "swallow", "ctypes"])
def test_case10_21_sigint_during_figures_is_an_interrupted_run(monkeypatch, tmp_path, then):
    code, folder = _sigint_during(monkeypatch, tmp_path, "make_figures", then)
    summary = _summary(folder)
    assert code == 130 and summary["status"] == "interrupted"
    assert "SIGINT" in summary["message"]
    on_disk = sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file())
    assert summary["outputs"] == sorted(on_disk, key=lambda p: (p.count("/"), p))
    assert "timeseries.npz" in summary["outputs"]
    assert ("report.md" in summary["outputs"]) == (then == "swallow")  # it comes after


@pytest.mark.e2e
def test_case10_21_sigint_between_the_loop_and_the_folder_is_an_interrupted_run(
    monkeypatch, tmp_path
):
    code, folder = _sigint_during(monkeypatch, tmp_path, "summarize", then="raise")
    assert code == 130 and _summary(folder)["status"] == "interrupted"


@pytest.mark.e2e
def test_case10_a_sigint_inside_a_weakref_callback_is_recorded_not_printed(
    monkeypatch, capsys, tmp_path
):
    """The CI failure of stop 8: a SIGINT landing in matplotlib's weakref callback was
    swallowed by Python with an "Exception ignored ... Traceback" report on stderr. The
    stop must still be the run's status, and nothing but the one stop line printed."""
    real = runner.make_figures

    class Node:
        pass

    def interrupted(*args, **kwargs):
        out = real(*args, **kwargs)
        node = Node()
        ref = weakref.ref(node, lambda _: (os.kill(os.getpid(), signal.SIGINT), time.sleep(0.5)))
        del node  # the callback runs, the signal lands inside it, Python swallows the stop
        assert ref() is None
        return out

    reported: list = []  # what Python would print as "Exception ignored in ..."
    monkeypatch.setattr(sys, "unraisablehook", reported.append)
    monkeypatch.setattr(runner, "make_figures", interrupted)
    args = ["run", str(CIRCLE10), *QUICK, "--set", "output.video=false"]
    code = main([*args, "--set", f"output.dir={tmp_path}"])
    err = capsys.readouterr().err
    summary = _summary(_only_folder(tmp_path))
    assert code == 130 and summary["status"] == "interrupted", (code, summary["status"])
    assert not reported and "Traceback" not in err, (reported, err)


def test_case10_a_stop_a_c_callback_swallowed_still_stops_the_command(monkeypatch, capsys):
    """A SIGINT that lands in a C callback (numba's compile-cache notifier, measured: a run
    interrupted 5.5 s in printed llvmlite's traceback and then completed with exit 0) is
    dropped by Python with an "Exception ignored" report. The CLI hands it back to the main
    thread: the command stops with 130 and one line, and nothing is reported."""

    class Node:
        pass

    def swallowed_then_busy(args):
        node = Node()
        ref = weakref.ref(node, lambda _: signal.default_int_handler(signal.SIGINT, None))
        del node  # KeyboardInterrupt inside the callback: Python can only report it
        assert ref() is None
        for _ in range(6000):  # 60 s or more: the handed-back stop lands here, else 0
            time.sleep(0.01)
        return 0

    reported: list = []
    monkeypatch.setattr(sys, "unraisablehook", reported.append)
    monkeypatch.setattr(cli, "_cmd_validate", swallowed_then_busy)
    assert main(["validate", str(CIRCLE10)]) == 130
    assert not reported
    assert capsys.readouterr().err.count("\n") == 1
    assert sys.unraisablehook == reported.append  # put back


def _run_folder_begun(out: Path) -> Callable[[], bool]:
    return lambda: bool(list(out.glob("*/scenario.yaml")))


def _writing_the_folder(line: str) -> bool:
    return line.startswith("progress: ") and "writing the run folder" in line


@pytest.mark.slow
@pytest.mark.e2e
def test_case10_sigint_at_any_moment_leaves_a_status_that_matches_the_exit_code(tmp_path):
    """SIGINT at several moments of a real run with figures and video, counted from what
    the process shows (its run folder begun: the scene, kernels and loop to come; its line
    that the figures and video are next) and never from its start: always one of 0 or 130,
    the summary's status the same, no traceback."""
    seen = set()
    moments = [("begun", 0.0), ("begun", 0.5), ("begun", 2.0), ("writing", 0.5), ("writing", 2.0)]
    for k, (moment, after_s) in enumerate(moments):
        out = tmp_path / f"r{k}"
        proc = subprocess.Popen(
            [sys.executable, "-m", "iiwa_coop.cli", "run", str(CIRCLE10), "--set",
             "duration=0.5", "--set", "output.width=160", "--set", "output.height=120",
             "--set", f"output.dir={out}"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "MUJOCO_GL": "egl"},
        )  # fmt: skip
        if moment == "begun":
            wait_until(_run_folder_begun(out), proc, "the run folder")
            err = ""
        else:
            err = stderr_until(proc, _writing_the_folder)
        time.sleep(after_s)
        proc.send_signal(signal.SIGINT)
        err += stderr_rest(proc)
        assert "Traceback" not in err and "Exception ignored" not in err, err
        assert proc.returncode in (0, 130), err
        status = _summary(_only_folder(out))["status"]
        assert status == {0: "completed", 130: "interrupted"}[proc.returncode], (moment, err)
        seen.add(status)
    assert "interrupted" in seen


# ---------------------------------------------------------------------- 11-19: no nonsense


@pytest.mark.e2e
def test_case11_duplicate_keys_name_the_key_and_both_lines(tmp_path):
    text = CIRCLE10.read_text() + "\ncontroller: {k: 3}\n"
    first = 1 + next(i for i, x in enumerate(text.splitlines()) if x.startswith("controller:"))
    last = len(text.splitlines())
    line = _refused("validate", str(_scenario(tmp_path, text)))
    assert f"line {last}" in line and f"line {first}" in line and "'controller'" in line


@pytest.mark.e2e
def test_case12_record_every_that_leaves_too_few_rows(tmp_path):
    line = _refused(
        "run", str(CIRCLE10), *QUICK, "--set", "output.record_every=100000", cwd=tmp_path
    )
    assert line.startswith("error: output.record_every: got 100000; expected at most 5")
    assert not (tmp_path / "runs").exists()


@pytest.mark.e2e
def test_case13_an_empty_settle_window_is_said_and_warned(tmp_path):
    rc, _, err = _cli(
        "run", str(CIRCLE10), "--set", "mode=kinematic", "--set", "duration=0.3", "--set",
        "settle_time=0.2999", *NO_VIEWS, "--set", f"output.dir={tmp_path}",
    )  # fmt: skip
    assert rc == 0, err
    assert "warning: settle_time: 0.2999 s is after the last recorded period" in err
    summary = _summary(_only_folder(tmp_path))
    assert summary["metrics_window_s"] == [0.0, pytest.approx(0.299)]
    assert summary["settle_time_s"] == 0.2999


def test_case13_an_interrupted_run_says_which_window_its_metrics_cover(tmp_path):
    s, _ = load_scenario(CIRCLE10, ["mode=kinematic", "duration=0.4", "output.video=false"])
    from iiwa_coop.results.metrics import summarize
    from iiwa_coop.run.sim import simulate

    rollout = simulate(s)
    rollout.series = {k: v[:100] for k, v in rollout.series.items()}  # stopped at 0.1 s
    metrics = summarize(rollout)
    assert metrics["metrics_window_s"] == [0.0, pytest.approx(0.099)]
    assert "cover the whole run, 0 s to 0.099 s" in runner.window_warnings(metrics)[0]


@pytest.mark.e2e
def test_case14_a_huge_line_direction_is_normalised(tmp_path):
    rc, _, err = _cli(
        "run", str(CIRCLE10), *QUICK, *NO_VIEWS, "--set", "trajectory={type: line}", "--set",
        "trajectory.direction=[1e308, 1e308, 1e308]", "--set", f"output.dir={tmp_path}",
    )  # fmt: skip
    assert rc == 0 and "Traceback" not in err and "RuntimeWarning" not in err, err
    with np.load(_only_folder(tmp_path) / "timeseries.npz") as series:
        r_d = series["r_d"]
    speed = 0.01  # m/s, the line's default
    expected = speed * series_t(r_d) / np.sqrt(3)
    np.testing.assert_allclose(r_d, np.repeat(expected[:, None], 3, axis=1), atol=1e-15)


def series_t(r_d: np.ndarray) -> np.ndarray:
    return np.arange(len(r_d)) * 0.001


@pytest.mark.e2e
def test_case15_an_unknown_camera_is_refused_at_load(tmp_path):
    for command in ("validate", "run"):
        line = _refused(command, str(CIRCLE10), *QUICK, "--set", "output.camera=nope", cwd=tmp_path)
        assert line == "error: output.camera: got 'nope'; expected one of auto, overview, top"
    assert not (tmp_path / "runs").exists()


@pytest.mark.e2e
def test_case16_20_a_huge_jitter_is_blamed_on_its_key_and_leaves_no_folder(tmp_path):
    line = _refused("run", str(CIRCLE10), "--set", "arms.placement_jitter=1e300", cwd=tmp_path)
    assert line.startswith("error: arms.placement_jitter: got 1e+300; expected <= 100 m")
    assert not (tmp_path / "runs").exists()


@pytest.mark.e2e
def test_case17_scene_never_writes_over_its_scenario_or_another_file(tmp_path):
    scenario = _scenario(tmp_path, CIRCLE10.read_text())
    before = scenario.read_text()
    line = _refused("scene", str(scenario), "--xml", str(scenario))
    assert "other than the scenario itself" in line and scenario.read_text() == before
    other = _scenario(tmp_path, "keep me", "other.xml")
    line = _refused("scene", str(scenario), "--xml", str(other))
    assert "--force" in line and other.read_text() == "keep me"
    rc, _, err = _cli("scene", str(scenario), "--xml", str(other), "--force")
    assert rc == 0 and other.read_text().startswith("<mujoco"), err


@pytest.mark.e2e
def test_case18_absurd_physics_is_warned_at_load_and_at_the_end(tmp_path):
    rc, _, err = _cli("validate", str(CIRCLE10), "--set", "payload.mass=1e9")
    assert rc == 0 and "warning: payload.mass: 1e+09 kg" in err and "plausible: 0.01 to 70" in err
    loss = "faults=[{type: packet_loss, probability: 1.0}]"
    rc, _, err = _cli("validate", str(CIRCLE10), "--set", loss)
    assert rc == 0 and "no message ever crosses" in err, err
    rc, _, err = _cli(
        "run", str(CIRCLE10), "--set", "duration=0.3", "--set", "arms.actuator_kv=1e-300",
        *NO_VIEWS, "--set", f"output.dir={tmp_path}",
    )  # fmt: skip
    assert rc == 0, err
    assert "warning: arms.actuator_kv: 1e-300 is outside the plausible range" in err
    assert "warning: the payload moved" in err and "did not carry it" in err
    assert "the payload moved" in (_only_folder(tmp_path) / "report.md").read_text()


@pytest.mark.e2e
def test_case19_paths_tilde_empty_and_compare_out(tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    rc, _, err = _cli(
        "run", str(CIRCLE10), *QUICK, *NO_VIEWS, "--set", "output.dir=~/x", cwd=tmp_path,
        HOME=str(home),
    )  # fmt: skip
    assert rc == 0, err
    assert _folders(home / "x") and not (tmp_path / "~").exists()
    line = _refused("run", str(CIRCLE10), "--set", 'output.dir=""', cwd=tmp_path)
    assert line == "error: output.dir: got ''; expected a folder name (not empty)"
    blocker = _scenario(tmp_path, "a file", "blocker")
    line = _refused("compare", str(CIRCLE10), *QUICK, "--out", str(blocker / "sub"))
    assert line.startswith("error: --out: got ")


# ------------------------------------------------------------------ 20-23: the run folder


@pytest.mark.e2e
def test_case20_a_killed_run_leaves_a_folder_that_says_so(tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "iiwa_coop.cli", "run", str(CIRCLE10), "--set", "duration=30",
         *NO_VIEWS, "--set", f"output.dir={tmp_path}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    wait_until(_run_folder_begun(tmp_path), proc, "the run folder")
    folder = _only_folder(tmp_path)
    running = _summary(folder)
    assert running["status"] == "running" and running["pid"] == proc.pid
    rc, out, _ = _cli("runs", str(tmp_path))
    assert rc == 0 and f"{folder.name}  running" in out
    proc.kill()
    proc.wait()
    stale = folder / f".timeseries.npz.p{proc.pid}.abcd1234.tmp"
    stale.write_bytes(b"\0" * 1000)  # what a kill -9 mid-write leaves
    rc, out, _ = _cli("runs", str(tmp_path))
    assert rc == 0 and f"{folder.name}  unfinished" in out
    rc, _, err = _cli("run", str(CIRCLE10), *QUICK, *NO_VIEWS, "--set", f"output.dir={tmp_path}")
    assert rc == 0, err
    assert not stale.exists()
    rc, out, _ = _cli("runs", str(tmp_path))
    assert "completed" in out and "0.05/0.05 s" in out and " m" in out


def test_case20_22_a_full_disk_while_writing_the_time_series(monkeypatch, capsys, tmp_path):
    def full(path, arrays):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(runner.outputs, "write_npz", full)
    args = ["run", str(CIRCLE10), *QUICK, *NO_VIEWS, "--quiet", "--set", f"output.dir={tmp_path}"]
    assert main(args) == 1
    line = _one_error(capsys.readouterr().err)
    assert line == (
        "error: writing the run folder: timeseries.npz: No space left on device (ENOSPC)"
    )
    summary = _summary(_only_folder(tmp_path))
    assert summary["status"] == "failed" and "timeseries.npz" in summary["message"]
    assert summary["outputs"] == ["scenario.yaml", "summary.json"]
    assert "tracking_error_max_m" in summary  # the metrics are kept


@pytest.mark.e2e
@pytest.mark.slow
def test_case22_a_real_full_disk(tmp_path):
    """A 1 MiB tmpfs as output.dir (needs root and mount; skipped elsewhere)."""
    mount = tmp_path / "tiny"
    mount.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)],
                          capture_output=True)  # fmt: skip
    if made.returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        rc, _, err = _cli(
            "run", str(CIRCLE10), "--set", "duration=2", *NO_VIEWS, "--set", f"output.dir={mount}"
        )
        assert rc == 1, err
        assert "timeseries.npz: No space left on device (ENOSPC)" in _one_error(err)
        folder = _only_folder(mount)
        assert _summary(folder)["status"] == "failed"
        assert not list(folder.glob(".*.tmp"))
    finally:
        subprocess.run(["umount", str(mount)], check=False)


def _modes(folder: Path) -> dict[str, int]:
    return {
        str(p.relative_to(folder)): stat.S_IMODE(p.stat().st_mode)
        for p in folder.rglob("*")
        if p.is_file()
    }


@pytest.mark.e2e
def test_case23_files_respect_the_umask(tmp_path):
    def umask022():
        os.umask(0o022)

    for command, extra in (("run", ["--set", "output.video=false"]), ("compare", ["--quiet"])):
        out = tmp_path / command
        flag = ["--set", f"output.dir={out}"] if command == "run" else ["--out", str(out)]
        proc = subprocess.run(
            [sys.executable, "-m", "iiwa_coop.cli", command, str(CIRCLE10), *QUICK, *extra, *flag],
            capture_output=True, text=True, timeout=HANG_S, preexec_fn=umask022,
            env={**os.environ, "MUJOCO_GL": "egl"},
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        modes = _modes(_only_folder(out))
        assert "summary.json" in modes and len(modes) >= 4
        assert set(modes.values()) == {0o644}, modes


# ------------------------------------------- the second campaign: exit 70 on bad input


def _b_yaml(tmp_path: Path) -> Path:
    """The campaign's base file: circle10, kinematic, 0.05 s, no video or figures."""
    text = _circle10_with(mode="kinematic", duration=0.05)
    raw = yaml.safe_load(text) | {"output": {"dir": "out", "video": False, "plots": False}}
    return _scenario(tmp_path, yaml.safe_dump(raw), "B.yaml")


@pytest.mark.e2e
@pytest.mark.parametrize(
    ("args", "sweep", "start"),
    [
        (["--set", "seed=" + "9" * 5000], None, "error: --set seed: got '5000 digits'"),
        (["--set", 'output.dir="out/a\\0b"'], None, "error: output.dir: got 'out/a\\x00b'"),
        (["--set", "output.dir=~nosuchuser/x"], None, "error: output.dir: got '~nosuchuser/x'"),
        ([], {"base": "s\0.yaml"}, "error: base: got 's\\x00.yaml'"),
        ([], {"random": {"n": 2, "keys": {"controller.k": {"log_uniform": [1, math.inf]}}}},
         "error: random.keys.controller.k: got [1.0, inf]; expected finite bounds"),
        ([], {"random": {"n": 2, "keys": {"controller.k": {"uniform": [-math.inf, 0]}}}},
         "error: random.keys.controller.k: got [-inf, 0.0]; expected finite bounds"),
    ],
)  # fmt: skip
def test_campaign2_exit_70_cases_are_one_line_and_exit_2(tmp_path, args, sweep, start):
    base = _b_yaml(tmp_path)
    if sweep is None:
        for command in ("validate", "run"):
            assert _refused(command, str(base), *args, cwd=tmp_path).startswith(start)
    else:
        body = {"name": "s", "base": "B.yaml"} | sweep
        path = _scenario(tmp_path, yaml.safe_dump(body), "sweep.yaml")
        assert _refused("sweep", str(path), "--out", "o", cwd=tmp_path).startswith(start)
    assert sorted(p.name for p in tmp_path.iterdir()) in (["B.yaml"], ["B.yaml", "sweep.yaml"])


@pytest.mark.e2e
def test_campaign2_runs_lists_a_summary_nested_100000_deep_as_unreadable(tmp_path):
    for name, text in (
        ("deep", "[" * 100_000 + "]" * 100_000),
        ("fine", '{"status": "completed"}'),
    ):
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_text(text)
    rc, out, err = _cli("runs", str(tmp_path))
    assert rc == 0 and err == "", err
    rows = [line.split()[:2] for line in out.splitlines()[1:]]
    assert sorted(rows) == [["deep", "unreadable"], ["fine", "completed"]]
