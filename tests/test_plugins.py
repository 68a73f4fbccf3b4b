"""Plug-in controllers (``controller.method: package.module:ClassName``): the example runs
through ``run`` and ``compare`` and tracks circle10 as the closed form of its consensus says;
every bad plug-in is one ``error:`` line with exit 2 before anything runs (no folder left);
a plug-in that fails during a run ends it as diverged, keeping what it recorded."""

from __future__ import annotations

import json
import re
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
    assert f"| metric | rnn | {EXAMPLE} |" in capsys.readouterr().out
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
