"""200 randomly mutated scenarios (seeded, so CI repeats them): keys dropped, values replaced
by values of other types, numbers scaled by up to 1e+-300, strings lengthened, unknown keys
added. Each must end in exit 0, 1 or 2 within a bound on its CPU time, with no traceback
and no raw Python warning, and exit 2 must never leave a folder. Most go through the CLI's
``main`` in this process (fast); a few through a subprocess."""

from __future__ import annotations

import collections
import copy
import math
import os
import random
import resource
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import pytest
import yaml

from iiwa_coop.cli import main
from tests.conftest import HANG_S

ROOT = Path(__file__).resolve().parents[1]
CIRCLE10 = ROOT / "scenarios" / "circle10.yaml"
N_SCENARIOS, N_SUBPROCESS, SEED = 200, 6, 20261216
CPU_BOUND_S = 30.0  # CPU seconds per scenario; the slowest measured: see the report
OTHER_TYPES: list[Any] = [None, True, False, "text", 3, -1, 0, 0.5, -2.5, [], {}, [1, 2],
                          {"a": 1}, "1e5", [[1], [3]], math.inf, -math.inf, math.nan]  # fmt: skip


def _base() -> dict[str, Any]:
    raw = yaml.safe_load(CIRCLE10.read_text())
    raw |= {"mode": "kinematic", "duration": 0.02}
    raw["topology"] = {"graph": "ring", "leaders": [1, 4, 7]}  # fewer paths into edge lists
    raw["output"] = {"dir": "runs", "video": False, "plots": False}
    return raw


def _paths(node: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path (dict keys and list indices) of ``node``."""
    found = []
    items = node.items() if isinstance(node, dict) else enumerate(node)
    for key, value in items:
        found.append((*prefix, key))
        if isinstance(value, dict | list):
            found += _paths(value, (*prefix, key))
    return found


def _parent(raw: Any, path: tuple) -> Any:
    for key in path[:-1]:
        raw = raw[key]
    return raw


def _scaled(value: Any, rng: random.Random) -> Any:
    if isinstance(value, bool):
        return not value
    exponent = rng.choice([300, -300, rng.randint(-300, 300), rng.randint(-3, 3)])
    if isinstance(value, int) and rng.random() < 0.5:
        return value * 10 ** abs(exponent) if exponent >= 0 else -value
    return float(value) * 10.0**exponent if value else 10.0**exponent


def mutate(raw: dict[str, Any], rng: random.Random) -> dict[str, Any]:
    """One to three mutations (mostly one) of a copy of ``raw``."""
    raw = copy.deepcopy(raw)
    for _ in range(rng.choice([1, 1, 1, 2, 3])):
        paths = _paths(raw)
        if not paths:
            break
        path = rng.choice(paths)
        parent, key = _parent(raw, path), path[-1]
        value = parent[key]
        kind = rng.choice(["drop", "type", "scale", "scale", "lengthen", "unknown"])
        if kind == "drop" and isinstance(parent, dict):
            del parent[key]
        elif kind == "scale" and isinstance(value, int | float):
            parent[key] = _scaled(value, rng)
        elif kind == "lengthen" and isinstance(value, str):
            parent[key] = value * rng.choice([2, 50, 1000, 100_000])
        elif kind == "lengthen" and isinstance(value, list):
            parent[key] = value * rng.choice([2, 100, 10_000])
        elif kind == "unknown" and isinstance(value, dict):
            value[rng.choice(["extra", "k", "contoller", "1"])] = rng.choice(OTHER_TYPES)
        else:
            parent[key] = copy.deepcopy(rng.choice(OTHER_TYPES))
    return raw


def _cpu_s() -> float:
    """CPU seconds so far of this process and of its ended subprocesses."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def _folders(base: Path) -> set[Path]:
    return {p for p in base.rglob("*") if p.is_dir() and (p / "scenario.yaml").exists()}


@pytest.mark.e2e
@pytest.mark.slow  # about 50 to 100 s on 2 shared cores
def test_200_mutated_scenarios_end_cleanly(tmp_path, monkeypatch, capsys):
    rng = random.Random(SEED)
    base = _base()
    monkeypatch.chdir(tmp_path)
    codes: collections.Counter[int] = collections.Counter()
    slowest = 0.0
    for k in range(N_SCENARIOS):
        path = tmp_path / f"m{k:03d}.yaml"
        path.write_text(yaml.safe_dump(mutate(base, rng), width=10**9))
        before = _folders(tmp_path)
        started = _cpu_s()
        if k < N_SUBPROCESS:
            proc = subprocess.run(
                [sys.executable, "-m", "iiwa_coop.cli", "run", str(path), "--quiet"],
                capture_output=True, text=True, timeout=HANG_S, cwd=tmp_path,
                env={**os.environ, "MUJOCO_GL": "egl"},
            )  # fmt: skip
            code, err = proc.returncode, proc.stderr
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # a raw numpy warning is a defect too
                code = main(["run", str(path), "--quiet"])
            err = capsys.readouterr().err
        cpu_s = _cpu_s() - started
        slowest = max(slowest, cpu_s)
        where = f"scenario {k} ({path.read_text()[:300]!r}): exit {code}, stderr {err[-500:]!r}"
        assert code in (0, 1, 2), where
        assert cpu_s < CPU_BOUND_S, where
        assert "Traceback" not in err and "Warning:" not in err, where
        assert all(len(line) < 400 for line in err.splitlines()), where
        if code == 2:
            assert _folders(tmp_path) == before, where
            assert sum(line.startswith("error:") for line in err.splitlines()) == 1, where
        codes[code] += 1
    print(f"exit codes of {N_SCENARIOS} mutated scenarios: {dict(codes)}; slowest {slowest:.1f} s")
    assert codes[0] >= 20 and codes[2] >= 20  # the mutator both keeps and breaks scenarios
