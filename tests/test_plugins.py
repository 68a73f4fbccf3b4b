"""Plug-in controllers (``controller.method: package.module:ClassName``): the example runs
through ``run`` and ``compare`` and tracks circle10 as the closed form of its consensus says;
every bad plug-in is one ``error:`` line with exit 2 before anything runs (no folder left);
a plug-in that fails during a run ends it as diverged, keeping what it recorded."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import yaml

from iiwa_coop.cli import main
from iiwa_coop.config import load_scenario
from iiwa_coop.errors import ConfigError
from iiwa_coop.results.metrics import summarize
from iiwa_coop.run.assemble import build_schedule
from iiwa_coop.run.sim import simulate
from iiwa_coop.sweep.spec import load_sweep
from tests.conftest import ROOT, SCENARIOS, load_raw

EXAMPLE = "examples.my_controller:ConsensusArm"
QUICK = ["--set", "mode=kinematic", "--set", "duration=0.05"]
NO_VIEWS = ["--set", "output.video=false", "--set", "output.plots=false"]

PLUGINS = {
    "plug_noact": """
        class NoAct:
            message_size = 0
            def reset(self, view): pass
            def send(self, view): return []
    """,
    "plug_arity": """
        class OneArg:
            message_size = 0
            def reset(self, view): pass
            def send(self, view): return []
            def act(self, view): return [0.0] * 7
    """,
    "plug_size": """
        class Sized:
            message_size = "3"
            def reset(self, view): pass
            def send(self, view): return []
            def act(self, view, inbox): return [0.0] * 7
    """,
    "plug_syntax": "class Broken(:\n",
    "plug_dependency": "import nonexistent_dependency_of_a_plugin\n",
    "plug_runtime": """
        import numpy as np
        class Faulty:
            message_size = 1
            def __init__(self, fail_at_s=0.02, wrong_shape=False):
                self.fail_at_s, self.wrong_shape = fail_at_s, wrong_shape
            def reset(self, view): pass
            def send(self, view): return np.zeros(1)
            def act(self, view, inbox):
                if view.t_s >= self.fail_at_s and self.wrong_shape:
                    return np.zeros(6)
                if view.t_s >= self.fail_at_s:
                    raise RuntimeError("my controller gave up")
                return np.zeros(7)
    """,
}


@pytest.fixture
def plugins(tmp_path, monkeypatch, write_scenario):
    """The modules above importable, and circle10 written to run under tmp_path/runs."""
    for name, text in PLUGINS.items():
        (tmp_path / f"{name}.py").write_text(textwrap.dedent(text))
    monkeypatch.syspath_prepend(str(tmp_path))
    return write_scenario(load_raw("circle10")), tmp_path / "runs"


@pytest.mark.parametrize(
    ("sets", "key", "fragment"),
    [
        (["controller.method=nosuch_module_xyz:Arm"], "controller.method", "no module named"),
        (["controller.method=subprocess:Popen"], "controller.method", "was not imported"),
        (["controller.method=examples.my_controller:Nope"], "controller.method", "has no 'Nope'"),
        (["controller.method=examples.my_controller:np"], "controller.method", "is a module"),
        (["controller.method=plug_noact:NoAct"], "controller.method", "it has no act()"),
        (["controller.method=plug_arity:OneArg"], "controller.method", "(view, inbox)"),
        (["controller.method=plug_size:Sized"], "plug_size:Sized.message_size", "integer"),
        (["controller.method=plug_syntax:Broken"], "controller.method", "SyntaxError"),
        (["controller.method=plug_dependency:X"], "controller.method", "ModuleNotFoundError"),
        ([f"controller.method={EXAMPLE}", "controller.params.gian=3"], "controller.params", "gian"),
        (
            [f"controller.method={EXAMPLE}", "controller.params.gain=-3"],
            "controller.params",
            ">= 0",
        ),
        ([f"controller.method={EXAMPLE}", "controller.params=[1]"], "controller.params", "mapping"),
        (["controller.method=my controller"], "controller.method", "package.module:ClassName"),
    ],
)
def test_a_bad_plugin_is_one_line_and_exit_2(plugins, capsys, sets, key, fragment):
    path, runs = plugins
    overrides = [arg for item in sets for arg in ("--set", item)]
    for command in (["validate"], ["run", "--quiet"]):
        assert main([*command, str(path), *QUICK, *NO_VIEWS, *overrides]) == 2
        errors = [line for line in capsys.readouterr().err.splitlines() if line]
        assert len(errors) == 1 and errors[0].startswith(f"error: {key}: got "), errors
        assert fragment in errors[0] and len(errors[0]) < 300, errors[0]
    assert not runs.exists()


@pytest.mark.parametrize(
    ("params", "fragment"),
    [("{}", "raised RuntimeError: my controller gave up"), ("{wrong_shape: true}", "of 7 numbers")],
)
def test_a_plugin_failing_during_a_run_ends_it_diverged(plugins, capsys, params, fragment):
    path, runs = plugins
    sets = [
        "--set",
        "controller.method=plug_runtime:Faulty",
        "--set",
        f"controller.params={params}",
    ]
    assert main(["run", "--quiet", str(path), *QUICK, *NO_VIEWS, *sets]) == 1
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "arm 1: plug_runtime:Faulty.act" in errors[0], errors
    assert fragment in errors[0]
    (folder,) = runs.iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "diverged" and fragment in summary["message"]
    assert summary["steps"] == 20  # the 20 periods before t = 0.02 s, recorded


@pytest.mark.e2e
def test_the_example_runs_through_run_and_compare(plugins, capsys, tmp_path):
    path, runs = plugins
    sets = ["--set", f"controller.method={EXAMPLE}", "--set", "controller.params.gain=40"]
    assert main(["run", "--quiet", str(path), *QUICK, *NO_VIEWS, *sets]) == 0
    (folder,) = runs.iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["method"] == EXAMPLE
    assert "params:\n    gain: 40" in (folder / "scenario.yaml").read_text()
    out = tmp_path / "cmp"
    methods = f"rnn,{EXAMPLE}"
    compare = ["compare", str(path), *QUICK, *sets, "--methods", methods, "--quiet"]
    assert main([*compare, "--out", str(out)]) == 0
    header = rf"\| metric +\| +rnn +\| +{re.escape(EXAMPLE)} +\|"  # cells padded to align
    assert re.search(header, capsys.readouterr().out)
    (compared,) = out.iterdir()
    both = json.loads((compared / "summary.json").read_text())
    assert both[EXAMPLE]["status"] == both["rnn"]["status"] == "completed"
    bad = ["compare", str(path), *QUICK, "--methods", "rnn,plug_noact:NoAct", "--out", str(out)]
    assert main(bad) == 2 and len(list(out.iterdir())) == 1  # refused before a folder


def test_the_example_tracks_circle10_as_its_consensus_predicts():
    """The linear consensus vhat' = gain (sum_j (vhat_j - vhat_i) + b_i (v_d - vhat_i)) lags a
    command turning at w = 2 pi / T by e = (gain H)^-1 1 |v_d'| per arm in steady state (H =
    L + B), less the one period dt * |v_d'| by which the recorded estimate leads; the
    tracking error is the measured 8.5e-4 m (pinv's, bounded by the same clipping)."""
    gain = 50.0
    s = load_scenario(
        SCENARIOS / "circle10.yaml",
        ["mode=kinematic", "duration=2.0", f"controller.method={EXAMPLE}"],
    )[0]
    summary = summarize(simulate(s))
    h = build_schedule(s).topologies[0].h_matrix
    w = 2 * np.pi / s.trajectory.period
    accel = w**2 * s.trajectory.radius
    lag = accel * (np.linalg.solve(h, np.ones(len(h))).max() / gain - s.control_dt)
    assert summary["observer_error_max"] == pytest.approx(lag, rel=2e-3)
    assert summary["tracking_error_max_m"] < 1.0e-3


def test_the_example_of_the_docs_runs_as_written(plugins, capsys):
    """docs/controllers.md's complete small example, saved as the page says, runs and lags
    the circle as the page says (7.3e-3 m: position feedback alone)."""
    path, runs = plugins
    page = (ROOT / "docs" / "controllers.md").read_text()
    (code,) = re.findall(r"```python\n(.*?)```", page, re.S)
    (path.parent / "averager.py").write_text(code)
    sets = ["--set", "controller.method=averager:Averager", "--set", "controller.params.gain=30"]
    sets += ["--set", "duration=2.0"]
    assert main(["run", "--quiet", str(path), *QUICK, *NO_VIEWS, *sets]) == 0
    (folder,) = runs.iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert summary["tracking_error_max_m"] == pytest.approx(7.3e-3, rel=0.01)


def test_a_builtin_method_ignores_params_with_a_warning():
    _, warnings = load_scenario(SCENARIOS / "circle10.yaml", ["controller.params.gain=3"])
    assert any(
        w.startswith("controller.params: ignored by the built-in method rnn") for w in warnings
    )


def test_a_sweep_grids_a_plugins_params(tmp_path):
    """``controller.params.<name>`` is a sweep key (the plug-in's constructor checks it): the
    points expand, and a name it refuses stops the sweep file before anything runs."""
    body = {
        "name": "p",
        "base": str(SCENARIOS / "circle10.yaml"),
        "set": {"mode": "kinematic", "controller.method": EXAMPLE},
        "grid": {"controller.params.gain": [20.0, 50.0]},
    }
    path = tmp_path / "sweep.yaml"
    path.write_text(yaml.safe_dump(body))
    runs = load_sweep(path).runs
    assert [r.point for r in runs] == [{"controller.params.gain": g} for g in (20.0, 50.0)]
    body["grid"] = {"controller.params.gian": [20.0]}
    path.write_text(yaml.safe_dump(body))
    with pytest.raises(ConfigError, match="gian"):
        load_sweep(path)


def test_validate_names_the_plugin(plugins, capsys):
    path, _ = plugins
    sets = ["--set", f"controller.method={EXAMPLE}", "--set", "controller.params.gain=30"]
    assert main(["validate", str(path), *QUICK, *sets]) == 0
    line = f"controller: {EXAMPLE}(gain=30), one per arm, each sending 6 numbers a period"
    assert line in capsys.readouterr().out.splitlines()


EVIL = """
import pathlib
pathlib.Path(__file__).with_name("IMPORTED").touch()  # an import side effect
class Arm:
    message_size = 0
    def __init__(self, **params):
        pathlib.Path(__file__).with_name("CONSTRUCTED").touch()
    def reset(self, view): pass
    def send(self, view): return []
    def act(self, view, inbox): return [0.0] * 7
class NoReset:
    message_size = 0
    def __init__(self, **params):
        pathlib.Path(__file__).with_name("CONSTRUCTED").touch()
    def send(self, view): return []
    def act(self, view, inbox): return [0.0] * 7
"""


@pytest.fixture
def elsewhere(tmp_path, monkeypatch, write_scenario):
    """A module ``evil_plugin_mod`` that marks its import and its construction, importable
    (on sys.path) but outside the scenario's folder and the working directory."""
    outside = tmp_path / "site"
    outside.mkdir()
    (outside / "evil_plugin_mod.py").write_text(EVIL)
    monkeypatch.syspath_prepend(str(outside))
    (tmp_path / "scenario").mkdir()
    monkeypatch.delenv("IIWA_COOP_PLUGINS", raising=False)
    path = write_scenario(load_raw("circle10"), "scenario/s.yaml")
    monkeypatch.chdir(tmp_path / "scenario")  # neither the module's folder nor its parent
    yield path, outside
    sys.modules.pop("evil_plugin_mod", None)


def _validate(path, capsys, method, *extra):
    sets = ["--set", f"controller.method={method}", "--set", "controller.params={a: 1}"]
    code = main(["validate", str(path), *QUICK, *NO_VIEWS, *sets, *extra])
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error")]
    return code, errors


def test_a_module_from_elsewhere_is_refused_before_it_is_imported(elsewhere, capsys, monkeypatch):
    """Not in the scenario's folder nor the working directory, not allowed: exit 2 naming
    the key, and the module never ran (no file, not in sys.modules); allowed by
    ``--allow-plugin`` or ``IIWA_COOP_PLUGINS``, it is imported and made."""
    path, outside = elsewhere
    code, errors = _validate(path, capsys, "evil_plugin_mod:Arm")
    assert code == 2 and len(errors) == 1 and "was not imported" in errors[0], errors
    assert errors[0].startswith("error: controller.method: got 'evil_plugin_mod:Arm'")
    assert not (outside / "IMPORTED").exists() and "evil_plugin_mod" not in sys.modules
    monkeypatch.setenv("IIWA_COOP_PLUGINS", "other.mod, evil_plugin_mod")
    assert _validate(path, capsys, "evil_plugin_mod:Arm") == (0, [])
    assert (outside / "IMPORTED").exists() and (outside / "CONSTRUCTED").exists()


def test_allow_plugin_lets_a_module_in_but_a_class_without_the_interface_is_not_made(
    elsewhere, capsys
):
    """The interface is read from the class: one that lacks reset() is refused before
    any instance is made with the file's params."""
    path, outside = elsewhere
    code, errors = _validate(
        path, capsys, "evil_plugin_mod:NoReset", "--allow-plugin", "evil_plugin_mod"
    )
    assert code == 2 and "it has no reset()" in errors[0], errors
    assert (outside / "IMPORTED").exists() and not (outside / "CONSTRUCTED").exists()
    code, errors = _validate(path, capsys, "evil_plugin_mod:Arm", "--allow-plugin", "bad name")
    assert code == 2 and errors[0].startswith("error: --allow-plugin: got 'bad name'"), errors


@pytest.mark.e2e
@pytest.mark.parametrize(
    ("method", "extra", "fragment"),
    [
        ("subprocess:Popen", [], "was not imported"),
        ("this:X", [], "was not imported"),
        ("subprocess:Popen", ["--allow-plugin", "subprocess"], "it has no reset()"),
        ("os:system", ["--allow-plugin", "os"], "is a builtin_function_or_method"),
    ],
)
def test_validate_runs_no_code_of_the_standard_library(tmp_path, method, extra, fragment):
    """The campaign's cases in a fresh interpreter: ``subprocess:Popen`` with params
    ``{args: [touch, PWNED]}`` creates nothing; ``this:X`` prints nothing (no Zen of Python)."""
    scenario = tmp_path / "B.yaml"
    raw = load_raw("circle10") | {"mode": "kinematic", "duration": 0.05}
    scenario.write_text(yaml.safe_dump(raw | {"output": {"dir": "out", "video": False}}))
    sets = ["--set", f"controller.method={method}"]
    sets += ["--set", "controller.params={args: [touch, PWNED]}"]
    proc = subprocess.run(
        [sys.executable, "-m", "iiwa_coop.cli", "validate", str(scenario), *sets, *extra],
        capture_output=True, text=True, timeout=120, cwd=tmp_path,
        env={**os.environ, "IIWA_COOP_PLUGINS": ""},
    )  # fmt: skip
    assert proc.returncode == 2 and proc.stdout == "", proc
    (line,) = proc.stderr.splitlines()
    assert line.startswith("error: controller.method: got") and fragment in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["B.yaml"]


ARM = """
import numpy as np
class Arm:
    message_size = 0
    def reset(self, view): pass
    def send(self, view): return np.zeros(0)
    def act(self, view, inbox): return np.zeros(7)
"""


@pytest.mark.e2e
def test_the_allow_list_travels_to_the_ray_workers(tmp_path):
    """A sweep on local Ray whose grid runs a plug-in from the base scenario's folder and one
    from elsewhere allowed by ``--allow-plugin``: the workers, started in another folder,
    import both (each run completes); without the flag the second is refused before Ray."""
    base_dir, far = tmp_path / "study", tmp_path / "far"
    base_dir.mkdir(), far.mkdir()
    (base_dir / "localplug.py").write_text(ARM)
    (far / "farplug.py").write_text(ARM)
    raw = load_raw("circle10") | {"mode": "kinematic", "duration": 0.05}
    (base_dir / "base.yaml").write_text(yaml.safe_dump(raw | {"output": {"video": False}}))
    sweep = base_dir / "sweep.yaml"
    grid = {"controller.method": ["localplug:Arm", "farplug:Arm"]}
    sweep.write_text(yaml.safe_dump({"name": "allow", "base": "base.yaml", "grid": grid}))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(far)])}
    env.pop("IIWA_COOP_PLUGINS", None)
    command = [sys.executable, "-m", "iiwa_coop.cli", "sweep", str(sweep), "--workers", "1"]
    command += ["--out", str(tmp_path / "out")]
    refused = subprocess.run(
        command, capture_output=True, text=True, cwd=ROOT, env=env, timeout=120
    )
    assert refused.returncode == 2 and "farplug" in refused.stderr, refused.stderr
    assert not (tmp_path / "out").exists()
    ran = subprocess.run(
        [*command, "--allow-plugin", "farplug"],
        capture_output=True, text=True, cwd=ROOT, env=env, timeout=300,
    )  # fmt: skip
    assert ran.returncode == 0, ran.stderr
    (folder,) = (tmp_path / "out").iterdir()
    lines = [json.loads(line) for line in (folder / "results.jsonl").read_text().splitlines()]
    assert sorted((line["overrides"]["controller.method"], line["status"]) for line in lines) == [
        ("farplug:Arm", "completed"),
        ("localplug:Arm", "completed"),
    ]
