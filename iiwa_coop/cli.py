"""The ``iiwa-coop`` command line.

Exit codes: 0 done, 1 the run diverged (MuJoCo warning, NaN, exploding state), 2 bad input
(nothing was run), 3 this machine lacks what the command needs (``view`` without a display),
70 an internal error (a bug: please report it), 130 interrupted by SIGINT, 143 terminated by
SIGTERM. A run that stops early still writes what it recorded.

Each subcommand imports the modules it runs when it runs, so that ``--help`` and
``validate`` load neither MuJoCo nor numba.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING

from iiwa_coop.errors import (
    ConfigError,
    EnvironmentProblem,
    IiwaCoopError,
    Terminated,
    UsageError,
)

if TYPE_CHECKING:
    from iiwa_coop.rollout import Rollout

EXIT_DIVERGED, EXIT_BAD_INPUT, EXIT_ENVIRONMENT, EXIT_INTERNAL = 1, 2, 3, 70
EXIT_SIGINT, EXIT_SIGTERM = 130, 143

HEADLINE = (
    ("status", "status", "{}"),
    ("tracking_error_max_m", "tracking error max (m)", "{:.3e}"),
    ("formation_error_max_m", "formation error max (m)", "{:.3e}"),
    ("observer_error_max", "observer error max (m/s)", "{:.3e}"),
    ("equality_residual_max", "equality residual max (m/s)", "{:.3e}"),
    ("stretch_max_m", "payload stretch max (m)", "{:.3e}"),
    ("weld_force_max_n", "weld force max (N)", "{:.3f}"),
    ("joint_angle_excess_max_rad", "joint angle excess (rad)", "{:.3e}"),
    ("joint_velocity_excess_max_rad_s", "joint speed excess (rad/s)", "{:.3e}"),
    ("infeasible_steps", "infeasible steps", "{}"),
    ("mujoco_warnings", "MuJoCo warnings", "{}"),
    ("realtime_factor", "realtime factor", "{:.2f}"),
)


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise Terminated()


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="iiwa-coop",
        description="KUKA iiwa arms carrying one payload under distributed RNN control "
        "(MuJoCo). Example: iiwa-coop run scenarios/circle10.yaml --set mode=kinematic",
        epilog="exit codes: 0 done, 1 diverged, 2 bad input, 3 no display (view), "
        "70 internal error, 130 SIGINT, 143 SIGTERM",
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
        return p

    strict = "an arm whose flange path leaves its reach is an error (exit 2), not a warning"
    run = scenario_command("run", "run a scenario and write its run folder")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--strict", action="store_true", help=strict)
    validate = scenario_command(
        "validate", "check a scenario, print its topologies and reachability; runs nothing"
    )
    validate.add_argument("--strict", action="store_true", help=strict)
    compare = scenario_command("compare", "run several methods on one scenario side by side")
    compare.add_argument(
        "--methods",
        default="rnn,no_feedback,pinv,qp",
        help="comma-separated: hold, rnn, no_feedback, pinv, qp, centralized",
    )
    compare.add_argument("--out", type=Path, default=None, help="base folder (default compare/)")
    compare.add_argument("--quiet", action="store_true", help="no progress line")
    scenario_command("view", "watch a scenario live in MuJoCo's viewer (needs a display)")
    scene = scenario_command("scene", "write the compiled MuJoCo scene of a scenario")
    scene.add_argument("--xml", required=True, type=Path, help="output MJCF file")
    from iiwa_coop.sweep.command import add_arguments as add_sweep_arguments

    add_sweep_arguments(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _on_sigterm)
    signal.signal(signal.SIGINT, signal.default_int_handler)  # also when started ignoring it
    handlers: dict[str, Callable[[argparse.Namespace], int]] = {
        "run": _cmd_run,
        "validate": _cmd_validate,
        "scene": _cmd_scene,
        "view": _cmd_view,
        "compare": _cmd_compare,
        "sweep": _cmd_sweep,
        "sweep-report": _cmd_sweep_report,
    }
    try:
        return handlers[args.command](args)
    except UsageError as err:  # a bug, not the user's input
        print(f"internal error (a bug in iiwa-coop; please report it): {err}", file=sys.stderr)
        return EXIT_INTERNAL
    except EnvironmentProblem as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_ENVIRONMENT
    except IiwaCoopError as err:
        print(f"error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as err:  # e.g. the disk filled up while a run folder was written
        print(f"error: {err}", file=sys.stderr)
        return EXIT_DIVERGED
    except KeyboardInterrupt as err:
        print("interrupted", file=sys.stderr)
        return EXIT_SIGTERM if isinstance(err, Terminated) else EXIT_SIGINT


def _print_warnings(warnings: list[str]) -> None:
    for line in dict.fromkeys(warnings):
        print(f"warning: {line}", file=sys.stderr)


def _cmd_validate(args: argparse.Namespace) -> int:
    from iiwa_coop.config import load_scenario
    from iiwa_coop.faults import fault_windows
    from iiwa_coop.reach import check_reach

    scenario, warnings = load_scenario(args.scenario, args.overrides)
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
    print(f"{args.scenario}: valid ({scenario.arms.count} arms, {scenario.mode} mode)")
    return 0


def _cmd_scene(args: argparse.Namespace) -> int:
    from iiwa_coop.build import build_scene_checked
    from iiwa_coop.config import load_scenario

    scenario, warnings = load_scenario(args.scenario, args.overrides)
    _print_warnings(warnings)
    scene = build_scene_checked(scenario)
    try:
        scene.write_xml(args.xml)
    except OSError as err:
        valid = f"expected a writable file path ({err.strerror})"
        raise ConfigError("--xml", str(args.xml), valid) from None
    print(f"wrote {args.xml} ({scene.n_arms} arms, nu = {scene.model.nu})")
    return 0


def _cmd_compare(args: argparse.Namespace) -> int:
    """Writes ``<out>/<name>-<timestamp>/`` (default ``compare/``) and prints the table."""
    from iiwa_coop import outputs
    from iiwa_coop.compare import DEFAULT_OUT_DIR, compare_methods, parse_methods
    from iiwa_coop.config import load_scenario

    methods = parse_methods(args.methods)
    scenario, warnings = load_scenario(args.scenario, args.overrides)
    _print_warnings(warnings)
    folder = outputs.new_run_folder(args.out or DEFAULT_OUT_DIR, scenario.name)
    started = time.perf_counter()
    progress = None if args.quiet or not sys.stderr.isatty() else _compare_progress
    result = compare_methods(scenario, methods, folder, progress=progress)
    if progress is not None:
        sys.stderr.write("\n")
    print(result.table)
    print(f"compare folder: {folder} ({time.perf_counter() - started:.1f} s)")
    for name, rollout in result.rollouts.items():
        if rollout.status == "interrupted":
            print(f"stopped during {name}: {rollout.message}; saved", file=sys.stderr)
            return _stop_code(rollout)
    diverged = [n for n, r in result.rollouts.items() if r.status == "diverged"]
    for name in diverged:
        print(f"error: {name} diverged: {result.rollouts[name].message}", file=sys.stderr)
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
    from iiwa_coop.viewer import view_scenario

    scenario, warnings = load_scenario(args.scenario, args.overrides)
    _print_warnings(warnings)
    return view_scenario(scenario)


class _Progress:
    """One status line: simulated time, wall time, realtime factor (terminals only)."""

    def __init__(self, duration_s: float, enabled: bool) -> None:
        self.duration_s, self.enabled = duration_s, enabled
        self.shown_s = 0.0
        self.state = (0.0, 0.0)

    def __call__(self, t_s: float, wall_s: float) -> None:
        self.state = (t_s, wall_s)
        if self.enabled and wall_s >= 1.0 and wall_s - self.shown_s >= 0.2:
            self.shown_s = wall_s
            self._draw(t_s, wall_s)

    def _draw(self, t_s: float, wall_s: float) -> None:
        bar = "#" * int(30 * t_s / self.duration_s)
        rtf = t_s / wall_s if wall_s > 0 else 0.0
        sys.stderr.write(
            f"\r[{bar:<30}] {t_s:6.2f}/{self.duration_s:g} s sim  {wall_s:6.1f} s wall  "
            f"x{rtf:.2f} realtime"
        )
        sys.stderr.flush()

    def close(self, t_s: float, wall_s: float) -> None:
        """The final state (the loop reports only every 200 periods), then a new line."""
        if self.enabled and self.shown_s:
            self._draw(t_s, wall_s)
            sys.stderr.write("\n")


def _cmd_run(args: argparse.Namespace) -> int:
    from iiwa_coop.config import load_scenario
    from iiwa_coop.reach import check_reach
    from iiwa_coop.runner import run_scenario

    scenario, warnings = load_scenario(args.scenario, args.overrides)
    reach = check_reach(scenario)
    if args.strict and reach.failing:
        raise reach.error()
    warnings += reach.warnings()
    _print_warnings(warnings)
    progress = _Progress(scenario.duration, sys.stderr.isatty() and not args.quiet)
    started = time.perf_counter()
    result = run_scenario(scenario, progress=progress, warnings=warnings)
    rollout = result.rollout
    progress.close(rollout.control_steps * scenario.control_dt, rollout.wall_time_s)
    _print_warnings([line for line in result.rollout.warnings if line not in warnings])
    metrics = result.metrics
    _print_table(metrics)
    print(f"run folder: {result.folder} ({time.perf_counter() - started:.1f} s)")
    status = result.rollout.status
    if status == "diverged":
        print(f"error: the run diverged: {result.rollout.message}", file=sys.stderr)
        return EXIT_DIVERGED
    if status == "interrupted":
        print(f"stopped: {result.rollout.message}; what was recorded is saved", file=sys.stderr)
        return _stop_code(rollout)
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


if __name__ == "__main__":
    sys.exit(main())
