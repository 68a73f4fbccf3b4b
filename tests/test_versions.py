"""The versions the package claims: every dependency has a lower bound, and the MuJoCo one
is the bound the package checks at import (the lowest-versions CI job installs each bound
and runs the quick tier; it also checks that an older MuJoCo is one line, exit 2)."""

from __future__ import annotations

import re
import tomllib

from iiwa_coop.world import MUJOCO_REQUIRED, _release
from tests.conftest import ROOT

DEPENDENCIES = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]


def _lower_bounds() -> dict[str, str]:
    bounds = {}
    for requirement in DEPENDENCIES:
        match = re.fullmatch(r"([\w-]+)>=([\d.]+)", requirement.split(";")[0].strip())
        assert match, f"{requirement}: expected NAME>=VERSION"
        bounds[match[1]] = match[2]
    return bounds


def test_every_dependency_has_a_lower_bound():
    assert len(_lower_bounds()) == len(DEPENDENCIES)


def test_the_mujoco_bound_is_the_one_checked_at_import():
    assert _lower_bounds()["mujoco"] == MUJOCO_REQUIRED
    assert _release("3.3.7") < _release(MUJOCO_REQUIRED) <= _release("4.0.0")
    assert _release("4.2.0rc1") > _release(MUJOCO_REQUIRED)
