"""Bad input that used to be an internal error (exit 70), fuzzed: values no key can hold
(YAML 1.1's sexagesimal and octal numbers, integers past Python's digit limit, null bytes,
``~nosuchuser``) at random keys, through ``--set`` and in the file; sweep files with a null
byte or an unbounded draw; ``results.jsonl`` lines that are no result; ``summary.json``
files that are no summary. The campaign's cases are among the seeds. Each is exit 2 with one
``error:`` line naming the key or the file and line, and Ray is never started."""

from __future__ import annotations

import json
import random

import pytest
import yaml

from iiwa_coop.cli import main
from iiwa_coop.sweep import execute
from iiwa_coop.sweep.execute import new_sweep_folder
from iiwa_coop.sweep.spec import load_sweep
from tests.conftest import load_raw
from tests.test_hostile import _one_error

SEED = 20261223
KEYS = ["output.dir", "name", "seed", "duration", "arms.count", "controller.k",
        "trajectory.period", "controller.method", "topology.graph"]  # fmt: skip
CAMPAIGN = [("seed", "9" * 5000), ("output.dir", '"out/a\\0b"'), ("output.dir", "~nosuchuser/x"),
            ("duration", "1:30"), ("arms.count", "010")]  # fmt: skip


def hostile_values(rng: random.Random) -> list[str]:
    """YAML texts no scenario key accepts."""
    return [
        f"{rng.randint(1, 59)}:{rng.randint(0, 59):02d}",  # sexagesimal
        f"{rng.randint(1, 59)}:{rng.randint(0, 59):02d}.{rng.randint(0, 9)}",
        f"{rng.choice(['', '-', '+'])}0{rng.randint(0, 4095):o}",  # leading-zero octal
        "9" * rng.randint(4001, 6000),  # past the integer digit limit
        f'"{rng.choice(["out", "a", ""])}\\0{rng.choice(["b", "/x", ""])}"',  # a null byte
        f"~nosuchuser{rng.randint(0, 10**6)}/x",
    ]


def _error(capsys) -> str:
    """The one ``error:`` line of what ``main`` wrote to stderr (no traceback)."""
    return _one_error(capsys.readouterr().err)


@pytest.fixture
def base(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(execute, "start_ray", _no_ray)
    raw = load_raw("circle10") | {"mode": "kinematic", "duration": 0.05}
    raw["output"] = {"dir": "out", "video": False, "plots": False}
    (tmp_path / "B.yaml").write_text(yaml.safe_dump(raw))
    return tmp_path / "B.yaml", raw


def _no_ray(*args):
    raise AssertionError("Ray was started")


def test_hostile_values_at_random_keys_are_one_line_naming_the_key(base, capsys):
    path, _ = base
    rng = random.Random(SEED)
    cases = [*CAMPAIGN, *((rng.choice(KEYS), v) for _ in range(8) for v in hostile_values(rng))]
    for key, text in cases:
        assert main(["validate", str(path), "--set", f"{key}={text}"]) == 2, (key, text[:40])
        line = _error(capsys)
        assert key in line and len(line) < 300, (key, line)
        assert not (path.parent / "out").exists()
    print(f"{len(cases)} hostile --set values refused")


def test_hostile_values_in_the_file_name_the_file_and_line(base, capsys):
    path, raw = base
    rng = random.Random(SEED + 1)
    top = ["name", "seed", "duration"]
    count = 0
    for _ in range(6):
        for text in hostile_values(rng):
            key = rng.choice(top)
            lines = yaml.safe_dump({k: v for k, v in raw.items() if k != key}).splitlines()
            at = rng.randint(0, len(lines))
            while at < len(lines) and lines[at].startswith(" "):  # not inside a section
                at += 1
            lines.insert(at, f"{key}: {text}")
            path.write_text("\n".join(lines) + "\n")
            assert main(["validate", str(path)]) == 2, text[:40]
            line = _error(capsys)
            assert f"{path} line {at + 1}:" in line or f"error: {key}:" in line, line
            count += 1
    print(f"{count} hostile values in the file refused")


def _sweep(tmp_path, body: dict):
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump({"name": "f", "base": "B.yaml"} | body))
    return path


def test_hostile_sweep_files_and_arguments_stop_before_ray(base, capsys):
    path, _ = base
    tmp = path.parent
    rng = random.Random(SEED + 2)
    bounds = [float("inf"), float("-inf"), float("nan"), 1e300, 2**63]
    inf = float("inf")
    cases = [({"base": "s\0.yaml"}, [], "base"),
             ({"random": {"n": 2, "keys": {"controller.k": {"log_uniform": [1, inf]}}}}, [],
              "random.keys.controller.k"),
             ({"random": {"n": 2, "keys": {"controller.k": {"uniform": [0, inf]}}}}, [],
              "random.keys.controller.k"),
             ({"seeds": 1}, ["--out", str(path)], "--out"),
             ({"seeds": 1}, ["--grace", "nan"], "--grace")]  # fmt: skip
    for _ in range(12):
        way = rng.choice(["uniform", "log_uniform"])
        pair = [1.0, rng.choice(bounds)] if rng.random() < 0.5 else [rng.choice(bounds), 1.0]
        body = {"random": {"n": 3, "keys": {"controller.alpha": {way: pair}}}}
        cases.append((body, [], "random.keys.controller.alpha"))
    for grace in ["inf", "-1", "-inf", "nan"]:
        cases.append(({"seeds": 1}, [f"--grace={grace}"], "--grace"))
    for body, args, key in cases:
        sweep = _sweep(tmp, body)
        assert main(["sweep", str(sweep), "--out", str(tmp / "o"), *args]) == 2, body
        line = _error(capsys)
        assert line.startswith(f"error: {key}: got"), line
        assert not (tmp / "o").exists()
    print(f"{len(cases)} hostile sweeps refused before Ray")


BAD_LINES = ["{not json}", '{"status": "completed"}', "[1, 2]", '"text"', "null",
             '{"id": 7, "status": "completed"}', '{"id": "0000"}', "[" * 100_000]  # fmt: skip


def test_results_lines_that_are_no_result_name_the_file_and_line(base, capsys):
    path, _ = base
    tmp = path.parent
    folder = new_sweep_folder(tmp / "sweeps", load_sweep(_sweep(tmp, {"seeds": 3})))
    good = json.dumps({"id": "0000", "status": "completed", "metrics": {}})
    for bad in BAD_LINES:
        (folder / "results.jsonl").write_text(f"{good}\n{bad}\n")
        for command in (["sweep-report", str(folder)], ["sweep", "--resume", str(folder)]):
            assert main(command) == 2, (command, bad[:40])
            line = _error(capsys)
            assert line.startswith(f"error: {folder / 'results.jsonl'} line 2: got"), line
            assert "--resume runs its run again" in line, line


def test_runs_lists_a_pathological_summary_as_unreadable_and_the_rest(tmp_path, capsys):
    summaries = {
        "a-deep": "[" * 100_000 + "]" * 100_000,  # the campaign's: nested 100,000 deep
        "b-list": "[1, 2]",
        "c-broken": '{"status": ',
        "d-binary": "\udcff\x00",
        "e-good": json.dumps({"status": "completed", "simulated_s": 2.0, "duration_s": 2.0}),
    }
    for name, text in summaries.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "summary.json").write_bytes(text.encode("utf-8", "surrogateescape"))
    assert main(["runs", str(tmp_path)]) == 0
    rows = {line.split()[0]: line.split()[1] for line in capsys.readouterr().out.splitlines()[1:]}
    assert rows == {name: "unreadable" for name in summaries if name != "e-good"} | {
        "e-good": "completed"
    }
