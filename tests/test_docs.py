"""The generated docs: the scenario-key reference is current and complete, and the API
reference builds from the docstrings without a warning."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from iiwa_coop.config import load_scenario, scenario_to_yaml
from iiwa_coop.config.reference import PAGE, render, sections

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted((ROOT / "scenarios").glob("*.yaml"))


def key_paths(value: Any, prefix: str = "") -> set[str]:
    """Every key path of a parsed scenario, ``[]`` for any entry of a list."""
    paths: set[str] = set()
    if isinstance(value, dict):
        for key, item in value.items():
            path = f"{prefix}.{key}" if prefix else str(key)
            paths |= {path} | key_paths(item, path)
    elif isinstance(value, list):
        for item in value:
            paths |= key_paths(item, f"{prefix}[]")
    return paths


def test_the_scenario_reference_is_current():
    """Regenerate with ``python -m iiwa_coop.config.reference`` when the schema changes."""
    assert (ROOT / PAGE).read_text() == render()


def test_every_key_of_the_shipped_scenarios_has_a_documented_row():
    """The resolved shipped scenarios (every default filled in, faults and orientation
    parts included) use no key the reference leaves out, and each row has a meaning."""
    rows = {key.path: key for section in sections() for key in section.keys}
    used: set[str] = set()
    for path in SCENARIOS:
        used |= key_paths(yaml.safe_load(scenario_to_yaml(load_scenario(path)[0])))
    assert len(used) > 80
    missing = sorted(p for p in used if p not in rows and not p.startswith("controller.params."))
    assert missing == []
    assert [p for p, key in rows.items() if not key.doc] == []


def test_every_module_has_a_place_in_the_api_reference():
    """Each module of the package is documented on one page of docs/api/, once."""
    files = sorted((ROOT / "iiwa_coop").rglob("*.py"))
    modules = {
        ".".join(f.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__") for f in files
    }
    documented = [
        line.split("::", 1)[1].strip()
        for page in sorted((ROOT / "docs" / "api").glob("*.rst"))
        for line in page.read_text().splitlines()
        if line.startswith(".. automodule::")
    ]
    assert len(modules) > 50
    assert sorted(documented) == sorted(modules)


@pytest.mark.e2e
def test_the_api_reference_builds_without_warnings(tmp_path):
    """Sphinx with autodoc renders every docstring's cross-references, warnings as errors
    (the ``docs`` extra, also in ``test``)."""
    command = ["-W", "--keep-going", "-q", "-b", "html", "docs", str(tmp_path / "html")]
    out = subprocess.run(
        [sys.executable, "-m", "sphinx", *command],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 0, out.stderr[-4000:]
    assert out.stderr.strip() == ""
    assert (tmp_path / "html" / "api" / "control.html").is_file()
