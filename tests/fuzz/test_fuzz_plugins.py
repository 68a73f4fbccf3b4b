"""Plug-in names that must not be imported: the campaign's cases (``subprocess:Popen``,
``this:X``) and names drawn from the standard library and the installed distributions. Each
is refused with one ConfigError naming ``controller.method`` before anything is imported:
``sys.modules`` is the same before and after, nothing is printed, no file is made."""

from __future__ import annotations

import copy
import importlib.metadata
import random
import sys

import pytest

from iiwa_coop.config import parse_scenario
from iiwa_coop.errors import ConfigError
from tests.conftest import load_raw

SEED, N_STDLIB, N_INSTALLED = 20261223, 80, 40
CASES = ["subprocess:Popen", "this:X", "antigravity:X", "__hello__:X", "os:system",
         "pty:spawn", "webbrowser:open", "os.path:join", "xml.etree.ElementTree:parse",
         "numpy:ndarray", "ray:remote", "yaml:load"]  # fmt: skip


def generated(rng: random.Random) -> list[str]:
    """The cases, then standard-library and installed top-level modules (some dotted),
    each with a made-up class name."""
    stdlib = sorted(name for name in sys.stdlib_module_names if not name.startswith("_"))
    installed = sorted(  # importable names only (mypyc's helper modules start with digits)
        name
        for name in set(importlib.metadata.packages_distributions()) - {"iiwa_coop"}
        if name.isidentifier()
    )
    names = rng.sample(stdlib, N_STDLIB) + rng.sample(installed, min(N_INSTALLED, len(installed)))
    dotted = [f"{name}.{rng.choice(['util', 'core', 'x'])}" for name in rng.sample(names, 10)]
    return CASES + [f"{name}:{rng.choice(['Arm', 'Popen', 'X'])}" for name in names + dotted]


def test_no_module_outside_the_allowed_folders_is_imported(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # the working directory holds no module
    monkeypatch.delenv("IIWA_COOP_PLUGINS", raising=False)
    raw = load_raw("circle10") | {"mode": "kinematic", "duration": 0.05}
    raw["output"] = {"dir": str(tmp_path / "out"), "video": False, "plots": False}
    parse_scenario(copy.deepcopy(raw))  # the checks' own imports, done once
    specs = generated(random.Random(SEED))
    for spec in specs:
        case = copy.deepcopy(raw)
        case["controller"] |= {"method": spec, "params": {"args": ["touch", "PWNED"]}}
        before = set(sys.modules)
        with pytest.raises(ConfigError) as err:
            parse_scenario(case)
        assert err.value.key == "controller.method" and "it was not imported" in str(err.value)
        assert set(sys.modules) == before, (spec, set(sys.modules) - before)
    out = capsys.readouterr()
    assert out.out == out.err == ""  # no Zen of Python, no "Hello world!"
    assert list(tmp_path.iterdir()) == []
    print(f"{len(specs)} plug-in names refused before import")
