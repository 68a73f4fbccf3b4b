"""``iiwa-coop sweep`` and ``iiwa-coop sweep-report``: check, estimate, run, report.

The sweep modules (and Ray) are imported when a command runs, not when the parser is built.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from iiwa_coop.errors import ConfigError

if TYPE_CHECKING:
    from iiwa_coop.sweep.spec import Sweep


def add_arguments(sub: argparse._SubParsersAction) -> None:
    """The two subcommands' arguments (called by :mod:`iiwa_coop.cli`)."""
    sweep = sub.add_parser("sweep", help="run many variants of a scenario on Ray (sweep file)")
    sweep.add_argument("sweep", nargs="?", help="sweep YAML file (optional with --resume)")
    sweep.add_argument("--workers", type=int, default=None, help="local CPUs (default: all)")
    sweep.add_argument(
        "--address", default=None, help="join a Ray cluster: auto or HOST:PORT (ray start)"
    )
    sweep.add_argument("--resume", type=Path, default=None, help="finish a sweep folder")
    sweep.add_argument("--out", type=Path, default=Path("sweeps"), help="base folder (sweeps/)")
    sweep.add_argument("--grace", type=float, default=30.0, help="s to let runs finish on SIGINT")
    sweep.add_argument(
        "--batch", default=None, metavar="K", help="runs per Ray task (default: chosen)"
    )
    sweep.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="add to the sweep's set: (every run), e.g. --set duration=2",
    )  # fmt: skip
    report = sub.add_parser("sweep-report", help="rebuild a sweep folder's figures and report")
    report.add_argument("folder", type=Path, help="sweep folder (holds results.jsonl)")


def main_sweep(args: argparse.Namespace) -> int:
    from iiwa_coop.sweep.execute import execute, new_sweep_folder, ray_environment, start_ray
    from iiwa_coop.sweep.spec import describe, estimate_cost_s

    _check_arguments(args)
    sweep, folder, done = _what_to_run(args)
    workers = args.workers or os.cpu_count() or 1
    todo = len(sweep.runs) - len(done)
    cost_s = estimate_cost_s(sweep) * todo / max(1, len(sweep.runs))
    where = f"the cluster at {args.address}" if args.address else f"{workers} local workers"
    print(
        f"{sweep.name}: {describe(sweep)}; {todo} to run; estimated {cost_s / 60:.1f} CPU-min, "
        f"about {cost_s / 60 / (1 if args.address else workers):.1f} min on {where} (a first "
        "guess: the time left is learnt from the first runs that finish)"
    )
    for line in sweep.warnings:
        print(f"warning: {line}", file=sys.stderr)
    if folder is not None and not todo:  # a finished sweep resumed: no Ray, the report again
        print(f"nothing to do: every run of {folder} has its result")
        _finish(folder)
        return 0
    ray_environment(args.address)
    try:
        import ray
    except ImportError:
        valid = "pip install ray (iiwa-coop's sweeps run on it)"
        raise ConfigError("ray", "not installed", valid) from None
    start_ray(workers, args.address)
    try:
        if folder is None:
            folder = new_sweep_folder(args.out, sweep)
        print(f"sweep folder: {folder}")
        code = execute(sweep, folder, done, grace_s=args.grace, batch=args.batch)
    finally:
        ray.shutdown()
    _finish(folder)
    return code


def _check_arguments(args: argparse.Namespace) -> None:
    """The command line's values, checked before anything is read or Ray is started."""
    from iiwa_coop.sweep.batches import check_batch
    from iiwa_coop.sweep.execute import split_address

    if args.batch is not None:
        args.batch = check_batch(args.batch)
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", args.workers, "expected a count >= 1")
    if not (math.isfinite(args.grace) and args.grace >= 0):
        raise ConfigError("--grace", args.grace, "expected a finite number of seconds >= 0")
    if args.address is not None and args.address != "auto":
        split_address(args.address)
    if args.resume is None:
        _check_out(args.out)


def _check_out(out: Path) -> None:
    """``--out`` is a folder, or can be made as one, that this user can write."""
    try:
        probe = out.expanduser().absolute()
        if probe.exists() and not probe.is_dir():
            raise ConfigError("--out", str(out), "expected a folder (this is a file)")
        while not probe.exists():
            probe = probe.parent
        usable = probe.is_dir() and os.access(probe, os.W_OK | os.X_OK)
    except (OSError, ValueError) as err:  # ValueError: a null byte
        raise ConfigError("--out", str(out), f"expected a usable folder path ({err})") from None
    if not usable:
        raise ConfigError("--out", str(out), "expected a folder this user can write")


def _what_to_run(args: argparse.Namespace) -> tuple[Sweep, Path | None, set[str]]:
    from iiwa_coop.sweep.execute import load_folder
    from iiwa_coop.sweep.spec import load_sweep

    if args.resume is None:
        if args.sweep is None:
            raise ConfigError("sweep", None, "expected a sweep file, or --resume FOLDER")
        return load_sweep(args.sweep, args.overrides), None, set()
    sweep, lines = load_folder(args.resume)
    if args.sweep is not None:
        again = load_sweep(args.sweep, args.overrides)
        if [r.as_dict() for r in again.runs] != [r.as_dict() for r in sweep.runs]:
            raise ConfigError("--resume", str(args.resume), f"expected a folder of {args.sweep}")
    elif args.overrides:
        raise ConfigError("--set", args.overrides[0], "expected none with --resume alone")
    return sweep, args.resume, {line["id"] for line in lines}


def _finish(folder: Path) -> None:
    from iiwa_coop.sweep.execute import load_folder
    from iiwa_coop.sweep.report import is_success, wilson_interval, write_report

    report = write_report(folder)
    sweep, lines = load_folder(folder)
    statuses: dict[str, int] = {}
    for line in lines:
        statuses[line["status"]] = statuses.get(line["status"], 0) + 1
    k, n = sum(is_success(sweep, line) for line in lines), len(lines)
    lo, hi = wilson_interval(k, n)
    counts = ", ".join(f"{count} {status}" for status, count in sorted(statuses.items()))
    print(f"recorded {n}/{len(sweep.runs)} runs ({counts or 'none'})")
    if n:
        print(f"success {k}/{n} = {k / n:.3f}, 95 % Wilson interval [{lo:.3f}, {hi:.3f}]")
    print(f"report: {report}")


def main_sweep_report(args: argparse.Namespace) -> int:
    _finish(args.folder)
    return 0
