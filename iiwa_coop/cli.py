"""The ``iiwa-coop`` command line.

Exit codes: 0 done, 1 the run diverged (MuJoCo warning, NaN, exploding state) or failed
(out of memory, a full disk), 2 bad input (nothing was run, no folder left), 3 this machine
lacks what the command needs (``view`` without a display), 70 an internal error (a bug:
please report it), 130 interrupted by SIGINT, 143 terminated by SIGTERM. A run that stops
early still writes what it recorded, and its ``summary.json`` status says which of these
it was. Every error that reaches :func:`main` becomes one ``error:`` line on stderr
(:func:`error_line`), never a traceback.

Each subcommand imports the modules it runs when it runs, so that ``--help`` loads neither
MuJoCo nor numba (``validate`` compiles the scene, to check its cameras; numba stays out).
"""

from __future__ import annotations

import _thread
import argparse
import contextlib
import errno
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, NoReturn, TextIO

from iiwa_coop.errors import (
    ConfigError,
    EnvironmentProblem,
    IiwaCoopError,
    Terminated,
    UsageError,
    short_repr,
    shorten,
)

if TYPE_CHECKING:
    from iiwa_coop.results.rollout import Rollout

COMMAND_STARTED = time.perf_counter()  # this module's import: the command's start
EXIT_DIVERGED, EXIT_BAD_INPUT, EXIT_ENVIRONMENT, EXIT_INTERNAL = 1, 2, 3, 70
EXIT_SIGINT, EXIT_SIGTERM = 130, 143
MAX_ERROR_CHARS = 299  # so that a line with its newline is under 300
PROGRESS_EVERY_S = 5.0  # a progress line this often when stderr is not a terminal
# Errors of the file system that say the input (a path the user chose) is bad.
BAD_PATH_ERRNOS = {errno.ENAMETOOLONG, errno.ENOENT, errno.ENOTDIR, errno.EISDIR, errno.EACCES}

HEADLINE = (
    ("status", "status", "{}"),
    ("tracking_error_max_m", "tracking error max (m)", "{:.3e}"),
    ("formation_error_max_m", "formation error max (m)", "{:.3e}"),
    ("payload_tracking_error_max_m", "payload tracking error max (m)", "{:.3e}"),
    ("payload_orientation_error_max_rad", "payload orientation error max (rad)", "{:.3e}"),
    ("observer_error_max", "observer error max (m/s)", "{:.3e}"),
    ("equality_residual_max", "equality residual max (m/s)", "{:.3e}"),
    ("stretch_max_m", "payload stretch max (m)", "{:.3e}"),
    ("weld_force_max_n", "weld force max (N)", "{:.3f}"),
    ("joint_angle_excess_max_rad", "joint angle excess (rad)", "{:.3e}"),
    ("joint_velocity_excess_max_rad_s", "joint speed excess (rad/s)", "{:.3e}"),
    ("infeasible_steps", "infeasible steps", "{}"),
    ("mujoco_warnings", "MuJoCo warnings", "{}"),
    ("realtime_factor", "realtime factor (start-up left out)", "{:.2f}"),
)


RESEND_AFTER_S = 0.01  # a stop a C callback swallowed is sent again this much later


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise Terminated()


def _stops_handed_back(previous: Callable[[Any], object]) -> Callable[[Any], None]:
    """A ``sys.unraisablehook`` for the CLI: a stop (KeyboardInterrupt / Terminated) raised
    where Python can only report and drop it (in a C callback, such as numba's compile cache
    notifier or a weakref callback) is not printed but handed back to the main thread as its
    signal again, where it stops the command as any other; anything else goes to
    ``previous``. The signal is re-sent a moment later (RESEND_AFTER_S) from a timer thread:
    sent from the hook, it would land in the hook, which Python drops too; one that lands
    there all the same is sent again."""

    def hook(unraisable: Any) -> None:
        if not isinstance(unraisable.exc_value, KeyboardInterrupt):
            previous(unraisable)
            return
        signum = signal.SIGTERM if isinstance(unraisable.exc_value, Terminated) else signal.SIGINT
        while True:
            try:
                resend = threading.Timer(RESEND_AFTER_S, _thread.interrupt_main, (signum,))
                resend.daemon = True
                resend.start()
                return
            except KeyboardInterrupt:
                continue

    return hook


class _Parser(argparse.ArgumentParser):
    """argparse, whose errors are one ``error:`` line naming ``--help`` (no usage block)."""

    commands: Mapping[str, argparse.ArgumentParser]  # the subcommands' parsers, by name

    def error(self, message: str) -> NoReturn:
        _say(_one_line(f"error: {self.prog}: {message}; see {self.prog} --help"))
        sys.exit(EXIT_BAD_INPUT)


def version_text() -> str:
    """``iiwa-coop 0.1.0 (git 264a6fe), MuJoCo 4.2.0``: the git commit where the package
    sits in a git checkout (an editable install), else left out."""
    from importlib import metadata

    from iiwa_coop import __version__

    text = f"iiwa-coop {__version__}"
    commit = _git_commit(Path(__file__).resolve().parent)
    if commit:
        text += f" (git {commit})"
    try:
        return f"{text}, MuJoCo {metadata.version('mujoco')}"
    except metadata.PackageNotFoundError:
        return f"{text}, MuJoCo not installed"


def _git_commit(folder: Path) -> str | None:
    import subprocess

    try:
        proc = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=folder, capture_output=True, text=True, timeout=10, check=False,
        )  # fmt: skip
    except (OSError, subprocess.TimeoutExpired):
        return None
    return proc.stdout.strip() if proc.returncode == 0 else None


class _VersionAction(argparse.Action):
    """``--version``: :func:`version_text`, then exit 0 (computed only when asked)."""

    def __init__(self, option_strings: list[str], dest: str, help: str | None = None) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help=help)

    def __call__(self, parser: argparse.ArgumentParser, *args: Any) -> None:
        print(version_text())
        parser.exit()


def _parser() -> _Parser:
    parser = _Parser(
        prog="iiwa-coop",
        description="KUKA iiwa arms carrying one payload under distributed RNN control "
        "(MuJoCo). Example: iiwa-coop run scenarios/circle10.yaml --set mode=kinematic",
        epilog="exit codes: 0 done, 1 diverged or failed, 2 bad input, 3 no display (view), "
        "70 internal error, 130 SIGINT, 143 SIGTERM",
    )
    parser.add_argument(
        "--version", action=_VersionAction, help="print the version, git commit and MuJoCo's"
    )
    sub = parser.add_subparsers(dest="command", required=True)

    def scenario_command(name: str, help_text: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_text)
        p.add_argument("scenario", help="scenario YAML file")
        p.add_argument(
            "--set",
            dest="overrides",
            action="append",
            default=[],
            metavar="KEY=VALUE",
            help="override a scenario key, e.g. --set controller.k=20 (repeatable)",
        )
        add_allow_plugin(p)
        return p

    strict = "an arm whose flange path leaves its reach is an error (exit 2), not a warning"
    force_help = "run even where the estimated cost passes its limit (see validate)"
    run = scenario_command("run", "run a scenario and write its run folder")
    run.add_argument("--quiet", action="store_true", help="no progress bar or progress lines")
    run.add_argument("--strict", action="store_true", help=strict)
    run.add_argument("--force", action="store_true", help=force_help)
    validate = scenario_command(
        "validate",
        "check a scenario, print its topologies, reachability and cost; runs nothing",
    )
    validate.add_argument("--strict", action="store_true", help=strict)
    validate.add_argument("--force", action="store_true", help="accept a cost past its limit")
    compare = scenario_command("compare", "run several methods on one scenario side by side")
    compare.add_argument(
        "--methods",
        default="rnn,no_feedback,pinv,qp",
        help="comma-separated: hold, rnn, no_feedback, pinv, qp, centralized, or plug-ins "
        "package.module:ClassName (given controller.params)",
    )
    compare.add_argument(
        "--tasks",
        default=None,
        help="comma-separated controller.task values (position, pose): every method runs with "
        "each, named method/task (default: the scenario's task)",
    )
    compare.add_argument("--out", type=Path, default=None, help="base folder (default compare/)")
    compare.add_argument("--quiet", action="store_true", help="no progress line")
    compare.add_argument("--force", action="store_true", help=force_help)
    scenario_command("view", "watch a scenario live in MuJoCo's viewer (needs a display)")
    scene = scenario_command("scene", "write the compiled MuJoCo scene of a scenario")
    scene.add_argument("--xml", required=True, type=Path, help="output MJCF file")
    scene.add_argument("--force", action="store_true", help="write over an existing file")
    runs = sub.add_parser("runs", help="list the run folders in DIR: status, duration, error")
    runs.add_argument("dir", nargs="?", default="runs", help="base folder (default runs/)")
    export = sub.add_parser(
        "export", help="write a finished run's (or sweep's) recording for another viewer"
    )
    export.add_argument("dir", type=Path, help="a run folder or a sweep folder")
    export.add_argument(
        "--rerun", action="store_true", required=True, help="a Rerun recording, DIR/run.rrd"
    )
    from iiwa_coop.sweep.command import add_arguments as add_sweep_arguments

    add_sweep_arguments(sub)
    add_allow_plugin(sub.choices["sweep"])
    parser.commands = sub.choices
    return parser


def add_allow_plugin(parser: argparse.ArgumentParser) -> None:
    """``--allow-plugin MODULE``: a plug-in module that may be imported from anywhere."""
    parser.add_argument(
        "--allow-plugin",
        dest="allow_plugin",
        action="append",
        default=[],
        metavar="MODULE",
        help="allow the plug-in module MODULE (and its submodules) to be imported from outside "
        "the scenario's folder and the working directory (repeatable; see also "
        "IIWA_COOP_PLUGINS)",
    )


def main(argv: list[str] | None = None) -> int:
    for stream in (sys.stdout, sys.stderr):  # an ASCII terminal still gets every line
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None:
            reconfigure(errors="backslashreplace")
    parser = _parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # named by the subcommand's parser, whose --help lists what it takes
        parser.commands[args.command].error(f"unrecognized arguments: {' '.join(unknown)}")
    shown, warnings.showwarning = warnings.showwarning, _show_warning
    unraisable = sys.unraisablehook
    sys.unraisablehook = _stops_handed_back(unraisable)
    signal.signal(signal.SIGTERM, _on_sigterm)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # also when started ignoring it
    handlers: dict[str, Callable[[argparse.Namespace], int]] = {
        "run": _cmd_run,
        "validate": _cmd_validate,
        "scene": _cmd_scene,
        "view": _cmd_view,
        "compare": _cmd_compare,
        "runs": _cmd_runs,
        "export": _cmd_export,
        "sweep": _cmd_sweep,
        "sweep-report": _cmd_sweep_report,
    }
    stdout = sys.stdout
    guarded = _GuardedStdout(stdout)
    sys.stdout = guarded
    try:
        if getattr(args, "allow_plugin", None):
            from iiwa_coop.arms.plugins import allow_plugins

            allow_plugins(args.allow_plugin)
        code = handlers[args.command](args)
        guarded.flush()
    except SystemExit:
        raise
    except BaseException as err:  # every error ends as one line and its exit code
        code, line = error_line(err)
        _say(line)
    finally:
        sys.stdout, warnings.showwarning, sys.unraisablehook = stdout, shown, unraisable
    if guarded.error is not None:  # what was done is done (and on disk): say so, keep its code
        _say(f"warning: standard output: {_os_reason(guarded.error)}; its text was lost")
    return code


class _GuardedStdout:
    """stdout that cannot fail a command: the first OSError (a full device, a closed pipe)
    is kept in ``error`` and later text dropped."""

    def __init__(self, inner: TextIO) -> None:
        self.inner = inner
        self.error: OSError | None = None

    def write(self, text: str) -> int:
        if self.error is None:
            try:
                return self.inner.write(text)
            except OSError as err:
                self._failed(err)
        return len(text)

    def flush(self) -> None:
        if self.error is None:
            try:
                self.inner.flush()
            except OSError as err:
                self._failed(err)

    def _failed(self, err: OSError) -> None:
        self.error = err
        with contextlib.suppress(OSError, ValueError):  # the text in its buffer goes nowhere
            os.dup2(os.open(os.devnull, os.O_WRONLY), self.inner.fileno())

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def _os_reason(err: OSError) -> str:
    from iiwa_coop.results.outputs import describe_os_error

    return describe_os_error(err)


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: TextIO | None = None,
    line: str | None = None,
) -> None:
    """A Python warning (numpy's overflow, say) as one ``warning:`` line, no source echo."""
    where = f"{Path(filename).name}:{lineno}"
    _say(_one_line(f"warning: {category.__name__} ({where}): {message}"))


def error_line(err: BaseException) -> tuple[int, str]:
    """The exit code and the one stderr line of an error that reached the top. An error
    raised while a stop was handled (a library that turns the KeyboardInterrupt of a SIGINT
    during an import into an error of its own) is that stop."""
    stop = _stop_in_chain(err)
    if stop is not None:
        return (EXIT_SIGTERM if isinstance(stop, Terminated) else EXIT_SIGINT), "interrupted"
    if isinstance(err, UsageError):  # a bug, not the user's input
        return EXIT_INTERNAL, _one_line(
            f"internal error (a bug in iiwa-coop; please report it): {err}"
        )
    if isinstance(err, EnvironmentProblem):
        return EXIT_ENVIRONMENT, _one_line(f"error: {err}")
    if isinstance(err, IiwaCoopError):
        return EXIT_BAD_INPUT, _one_line(f"error: {err}")
    if isinstance(err, RecursionError):
        return EXIT_BAD_INPUT, "error: input nested too deeply (RecursionError)"
    if isinstance(err, MemoryError):
        return EXIT_DIVERGED, "error: out of memory (MemoryError); nothing more was written"
    if isinstance(err, UnicodeError):
        return EXIT_BAD_INPUT, _one_line(f"error: text that cannot be encoded or decoded: {err}")
    if isinstance(err, OSError):
        where = f"{short_repr(str(err.filename))}: " if err.filename is not None else ""
        if err.errno == errno.ENOSPC and err.filename is None:
            where = "writing the output: "
        code = EXIT_BAD_INPUT if err.errno in BAD_PATH_ERRNOS else EXIT_DIVERGED
        return code, _one_line(f"error: {where}{_os_reason(err)}")
    return EXIT_INTERNAL, _one_line(
        f"internal error (a bug in iiwa-coop; please report it): {type(err).__name__}: {err}"
    )


def _stop_in_chain(err: BaseException) -> KeyboardInterrupt | None:
    """The KeyboardInterrupt (or Terminated) among ``err``, its cause and its context."""
    seen: set[int] = set()
    link: BaseException | None = err
    while link is not None and id(link) not in seen:
        if isinstance(link, KeyboardInterrupt):
            return link
        seen.add(id(link))
        link = link.__cause__ or link.__context__
    return None


def _one_line(line: str) -> str:
    """``line`` on one line, whatever the message held, cut to MAX_ERROR_CHARS."""
    return shorten(" ".join(line.split()), MAX_ERROR_CHARS)


def _say(line: str) -> None:
    with contextlib.suppress(OSError, ValueError):
        print(line, file=sys.stderr, flush=True)


def _print_warnings(warnings: list[str]) -> None:
    for line in dict.fromkeys(warnings):
        print(f"warning: {line}", file=sys.stderr)


def _cmd_validate(args: argparse.Namespace) -> int:
    from iiwa_coop.arms.plugins import describe, is_plugin
    from iiwa_coop.comms.faults import fault_windows
    from iiwa_coop.config import load_scenario
    from iiwa_coop.config.checks import check_cost, describe_cost, estimate_cost
    from iiwa_coop.run.reach import check_reach
    from iiwa_coop.run.runner import prepare_scene

    scenario, warnings = load_scenario(args.scenario, args.overrides)
    cost = estimate_cost(scenario) if args.force else check_cost(scenario)
    prepare_scene(scenario)  # MuJoCo compiles it; output.camera must be one of its cameras
    reach = check_reach(scenario)
    if args.strict and reach.failing:
        raise reach.error()
    _print_warnings(warnings + reach.warnings())
    k1, k2 = scenario.observer.k1, scenario.observer.k2
    for _, t_s, entry in scenario.graph_entries():
        graph = scenario.graph(entry)
        leaders = [i + 1 for i in range(graph.n_arms) if graph.leaders[i]]
        ok, _ = graph.gain_condition(k1, k2)
        print(
            f"t >= {t_s:g} s: {len(graph.edges)} edges, leaders {leaders}, "
            f"lambda_min(H) = {graph.lambda_min_h:.4f}; gain condition k1 < 4 k2 lambda_min(H): "
            f"{k1:g} < {4 * k2 * graph.lambda_min_h:.4g} {'holds' if ok else 'is VIOLATED'}"
        )
    for window in fault_windows(scenario):
        print(f"{window.label}: in force for {window.start_s:g} s <= t < {window.end_s:g} s")
    for arm in reach.arms:
        print(f"reachability: {arm.line()}")
    for line in reach.clearance_lines():
        print(line)
    if is_plugin(scenario.controller.method):
        print(f"controller: {describe(scenario.controller.method, scenario.controller.params)}")
    print(f"cost: {describe_cost(cost)}")
    print(f"{args.scenario}: valid ({scenario.arms.count} arms, {scenario.mode} mode)")
    return 0


def _cmd_scene(args: argparse.Namespace) -> int:
    from iiwa_coop.config import load_scenario
    from iiwa_coop.run.assemble import build_scene_checked

    scenario, warnings = load_scenario(args.scenario, args.overrides)
    _print_warnings(warnings)
    _check_xml_target(args.xml, Path(args.scenario), args.force)
    scene = build_scene_checked(scenario)
    try:
        scene.write_xml(args.xml)
    except OSError as err:
        valid = f"expected a writable file path ({err.strerror})"
        raise ConfigError("--xml", str(args.xml), valid) from None
    print(f"wrote {args.xml} ({scene.n_arms} arms, nu = {scene.model.nu})")
    return 0


def _check_xml_target(xml: Path, scenario: Path, force: bool) -> None:
    """Never write over the scenario itself; over another file only with ``--force``."""
    try:
        exists = xml.exists()
        same = exists and scenario.exists() and xml.samefile(scenario)
    except OSError as err:
        raise ConfigError("--xml", str(xml), f"expected a usable path ({err.strerror})") from None
    if same:
        raise ConfigError("--xml", str(xml), "expected a file other than the scenario itself")
    if exists and not force:
        raise ConfigError("--xml", str(xml), "the file exists; pass --force to write over it")


def _cmd_compare(args: argparse.Namespace) -> int:
    """Writes ``<out>/<name>-<timestamp>/`` (default ``compare/``) and prints the table."""
    from iiwa_coop.config import load_scenario
    from iiwa_coop.config.checks import check_cost
    from iiwa_coop.results import outputs
    from iiwa_coop.run.compare import (
        DEFAULT_OUT_DIR,
        compare_methods,
        parse_methods,
        parse_tasks,
        task_variants,
        terminal_table,
        with_method,
    )
    from iiwa_coop.run.runner import prepare_scene

    methods = parse_methods(args.methods)
    given = [name.strip() for name in args.methods.split(",") if name.strip()]
    twice = sorted({name for name in given if given.count(name) > 1})
    if twice:
        _say(_one_line(f"warning: --methods: {', '.join(twice)} given more than once; run once"))
    tasks = None if args.tasks is None else parse_tasks(args.tasks)
    scenario, warnings = load_scenario(args.scenario, args.overrides)
    for method in methods:  # a plug-in that cannot be loaded is refused before any folder
        for task in task_variants(tasks):
            with_method(scenario, method, task)
    if not args.force:
        check_cost(scenario)
    scene = prepare_scene(scenario)
    _print_warnings(warnings)
    key = "--out" if args.out is not None else "output.dir"
    folder = outputs.new_run_folder(args.out or DEFAULT_OUT_DIR, scenario.name, key)
    started = time.perf_counter()
    progress = None if args.quiet or not sys.stderr.isatty() else _compare_progress
    result = compare_methods(scenario, methods, folder, progress, scene, tasks)
    if progress is not None:
        sys.stderr.write("\n")
    print(terminal_table(result.metrics))
    print(f"compare folder: {folder} ({time.perf_counter() - started:.1f} s)")
    for name, rollout in result.rollouts.items():
        if rollout.status == "interrupted":
            print(f"stopped during {name}: {rollout.message}; saved", file=sys.stderr)
            return _stop_code(rollout)
    diverged = [n for n, r in result.rollouts.items() if r.status == "diverged"]
    for name in diverged:
        _say(_one_line(f"error: {name} diverged: {result.rollouts[name].message}"))
    return EXIT_DIVERGED if diverged else 0


def _compare_progress(method: str, t_s: float, wall_s: float) -> None:
    sys.stderr.write(f"\r{method:<12} {t_s:7.2f} s sim  {wall_s:6.1f} s wall")
    sys.stderr.flush()


def _stop_code(rollout: Rollout) -> int:
    return EXIT_SIGTERM if rollout.stop_signal == "SIGTERM" else EXIT_SIGINT


def _cmd_sweep(args: argparse.Namespace) -> int:
    from iiwa_coop.sweep.command import main_sweep

    return main_sweep(args)


def _cmd_sweep_report(args: argparse.Namespace) -> int:
    from iiwa_coop.sweep.command import main_sweep_report

    return main_sweep_report(args)


def _cmd_view(args: argparse.Namespace) -> int:
    from iiwa_coop.config import load_scenario
    from iiwa_coop.run.viewer import view_scenario

    scenario, warnings = load_scenario(args.scenario, args.overrides)
    _print_warnings(warnings)
    return view_scenario(scenario)


class _Progress:
    """Simulated time, wall time, realtime factor: one redrawn status line on a terminal,
    else one line every PROGRESS_EVERY_S (also while one long control period runs: a
    heartbeat thread repeats the last state), none when ``quiet``."""

    def __init__(
        self,
        duration_s: float,
        terminal: bool,
        quiet: bool,
        compiling: str | None = None,
        writes: str = "figures, video",
    ) -> None:
        self.duration_s, self.terminal, self.quiet = duration_s, terminal, quiet
        self.compiling = compiling  # said once the run has begun (its folder exists)
        self.announced = False
        self.writing = f"writing the run folder ({writes})"
        self.shown_s = 0.0
        self.state = (0.0, 0.0)
        self.started = time.perf_counter()
        self._lock = threading.Lock()
        self._done = threading.Event()
        self.written_up = False  # the end of the simulation said (_simulated)
        self._beat = None
        if not quiet and not terminal:
            self._beat = threading.Thread(target=self._heartbeat, daemon=True)
            self._beat.start()

    def __call__(self, t_s: float, wall_s: float) -> None:
        self.state = (t_s, wall_s)
        if self.quiet:
            return
        if self.compiling and not self.announced:  # the first call: the run has begun
            self.announced = True
            with contextlib.suppress(OSError, ValueError):
                print(f"{'' if self.terminal else 'progress: '}{self.compiling}", file=sys.stderr)
        if t_s >= self.duration_s:  # the last period: the run folder is written next
            self._simulated(t_s, wall_s)
        elif self.terminal and wall_s >= 1.0 and wall_s - self.shown_s >= 0.2:
            self.shown_s = wall_s
            self._draw(t_s, wall_s)
        elif not self.terminal and wall_s - self.shown_s >= PROGRESS_EVERY_S:
            self._line(t_s, wall_s)

    def _heartbeat(self) -> None:
        while not self._done.wait(PROGRESS_EVERY_S / 2):
            wall_s = time.perf_counter() - self.started
            if wall_s - self.shown_s >= PROGRESS_EVERY_S:
                self._line(self.state[0], wall_s)

    def _line(self, t_s: float, wall_s: float) -> None:
        done = t_s >= self.duration_s
        if done:
            text = f"{self.writing}, {wall_s:.0f} s wall"
        elif t_s == 0.0 and self.compiling and self.announced:
            text = f"{self.compiling}, {wall_s:.0f} s wall"
        else:
            text = f"{t_s:.2f}/{self.duration_s:g} s simulated, {wall_s:.0f} s wall"
        with self._lock:
            self.shown_s = wall_s
            with contextlib.suppress(OSError, ValueError):
                print(f"progress: {text}", file=sys.stderr, flush=True)

    def _simulated(self, t_s: float, wall_s: float) -> None:
        """The simulation's end, said once: the figures and the video come next."""
        if self.written_up:
            return
        self.written_up = True
        if self.terminal:
            self._draw(t_s, wall_s)
            sys.stderr.write(f"\n{self.writing} ...\n")
            sys.stderr.flush()
            return
        with self._lock:
            self.shown_s = wall_s
            with contextlib.suppress(OSError, ValueError):
                print(
                    f"progress: {t_s:g}/{self.duration_s:g} s simulated in {wall_s:.1f} s wall; "
                    f"{self.writing}",
                    file=sys.stderr,
                    flush=True,
                )

    def _draw(self, t_s: float, wall_s: float) -> None:
        bar = "#" * int(30 * t_s / self.duration_s)
        sys.stderr.write(
            f"\r[{bar:<30}] {t_s:6.2f}/{self.duration_s:g} s sim  {wall_s:6.1f} s wall"
        )
        sys.stderr.flush()

    def stop(self) -> None:
        """No more heartbeat lines: the heartbeat has ended when this returns (a line it was
        printing is out before the command's next output)."""
        self._done.set()
        if self._beat is not None:
            self._beat.join()

    def close(self, t_s: float, wall_s: float) -> None:
        """The final state (the loop reports only every 200 periods), then a new line."""
        self.stop()
        if self.terminal and not self.quiet and self.shown_s and not self.written_up:
            self._draw(t_s, wall_s)
            sys.stderr.write("\n")


def _cmd_run(args: argparse.Namespace) -> int:
    from iiwa_coop.config import load_scenario
    from iiwa_coop.config.checks import check_cost
    from iiwa_coop.run.reach import check_reach
    from iiwa_coop.run.runner import compile_note, run_scenario

    scenario, warnings = load_scenario(args.scenario, args.overrides)
    if not args.force:
        check_cost(scenario)  # before the reach check, whose samples grow with the duration
    reach = check_reach(scenario)
    if args.strict and reach.failing:
        raise reach.error()
    warnings += reach.warnings()
    _print_warnings(warnings)
    cold = compile_note(scenario)
    progress = _Progress(
        scenario.duration, sys.stderr.isatty(), args.quiet, cold, _folder_contents(scenario)
    )
    started = time.perf_counter()
    try:
        result = run_scenario(scenario, progress=progress, warnings=warnings, force=args.force)
    finally:
        progress.stop()
    rollout = result.rollout
    progress.close(rollout.control_steps * scenario.control_dt, rollout.wall_time_s)
    _print_warnings([line for line in result.rollout.warnings if line not in warnings])
    metrics = result.metrics
    _print_table(metrics)
    print(f"run folder: {result.folder} ({_time_spent(result, started)})")
    status = result.rollout.status
    if status == "diverged":
        _say(_one_line(f"error: the run diverged: {result.rollout.message}"))
        return EXIT_DIVERGED
    if status == "failed":
        _say(_one_line(f"error: {result.rollout.message}"))
        return EXIT_DIVERGED
    if status == "interrupted":
        print(f"stopped: {result.rollout.message}; what was recorded is saved", file=sys.stderr)
        return _stop_code(rollout)
    return 0


def _folder_contents(s: Any) -> str:
    """What the run folder gets besides its summary and time series, for the progress."""
    parts = [name for name, on in (("figures", s.output.plots), ("video", s.output.video),
             ("Rerun recording", s.output.rerun)) if on]  # fmt: skip
    return ", ".join(parts) or "summary and time series"


def _time_spent(result: Any, run_started: float) -> str:
    """``61.6 s: 17.4 s loading and checks, 31.0 s start-up, 6.3 s simulating, 6.9 s metrics
    and writing``: the seconds since the command started (its imports included), where they
    went. The start-up is the scene, the controller and the first period (which compiles
    numba's kernels on a cold cache)."""
    rollout, now = result.rollout, time.perf_counter()
    before, startup = run_started - COMMAND_STARTED, rollout.startup_s
    simulating = max(0.0, rollout.wall_time_s - startup)
    writing = max(0.0, now - run_started - rollout.wall_time_s)
    return (
        f"{now - COMMAND_STARTED:.1f} s: {before:.1f} s loading and checks, {startup:.1f} s "
        f"start-up, {simulating:.1f} s simulating, {writing:.1f} s metrics and writing"
    )


def _cmd_runs(args: argparse.Namespace) -> int:
    from iiwa_coop.results.outputs import list_runs

    if not Path(args.dir).is_dir():
        _say(_one_line(f"error: runs: got {str(args.dir)!r}; expected a folder of run folders"))
        return EXIT_BAD_INPUT
    rows = list_runs(args.dir)
    if not rows:
        print(f"no run folders in {args.dir}")
        return 0
    width = max(len(r["name"]) for r in rows)
    method = max(len("method"), *(len(r["method"]) for r in rows))
    print(
        f"{'name':<{width}}  {'status':<11}  {'method':<{method}}  {'duration':>9}  "
        "tracking error max"
    )
    for r in rows:
        print(
            f"{r['name']:<{width}}  {r['status']:<11}  {r['method']:<{method}}  "
            f"{r['duration']:>9}  {r['tracking']}"
        )
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    """``DIR/run.rrd`` of a run folder, or of a sweep folder (one with ``sweep.yaml``)."""
    from iiwa_coop.results.rerun import RECORDING_FILE, import_rerun

    import_rerun()  # the one-line install hint before any work
    started = time.perf_counter()
    if (args.dir / "sweep.yaml").is_file():
        from iiwa_coop.sweep.report import write_recording

        path = write_recording(args.dir)
    else:
        from iiwa_coop.results.rerun import read_run, write_run_recording
        from iiwa_coop.run.assemble import build_scene_checked, build_schedule

        run = read_run(args.dir)
        scene, schedule = build_scene_checked(run.scenario), build_schedule(run.scenario)
        path = write_run_recording(args.dir / RECORDING_FILE, run, scene, schedule)
    size_mb = path.stat().st_size / 1e6
    print(f"recording: {path} ({size_mb:.1f} MB, {time.perf_counter() - started:.1f} s)")
    print(f"open it with: rerun {path}")
    return 0


def _print_table(metrics: dict) -> None:
    rows = [
        (label, fmt.format(metrics[key]))
        for key, label, fmt in HEADLINE
        if metrics.get(key) is not None
    ]
    width = max(len(label) for label, _ in rows)
    print(f"{metrics['scenario']} ({metrics['mode']}, {metrics['method']}, {metrics['arms']} arms)")
    for label, value in rows:
        print(f"  {label:<{width}}  {value}")


def entry() -> None:
    """The ``iiwa-coop`` process: :func:`main`, then exit with its code. Once main has
    returned, the run's status is on disk and the exit code must say the same: no signal
    while the interpreter shuts down changes it, and neither does CPython's memory of a
    KeyboardInterrupt that escaped an extension's own Python call during the imports (a
    SIGINT there, which main reported as ``interrupted``, 130), which would make
    ``python -m`` end by SIGINT itself. So the streams are flushed and the process ends
    with ``os._exit`` (what is written is written; Ray is shut down by its command)."""
    code = main()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    os._exit(code)


if __name__ == "__main__":
    entry()
