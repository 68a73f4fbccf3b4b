"""The random-policy loops of docs/envs.md run as they are written there."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import HANG_S

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "envs.md"
BLOCKS = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.DOTALL)


def test_the_doc_has_its_loops():
    assert len(BLOCKS) >= 1
    assert all(len(block.strip().splitlines()) <= 12 for block in BLOCKS)


@pytest.mark.e2e
@pytest.mark.parametrize("block", BLOCKS, ids=[f"block{k}" for k in range(len(BLOCKS))])
def test_a_loop_of_the_doc_runs(block):
    env = os.environ | {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    out = subprocess.run(
        [sys.executable, "-c", block],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
        timeout=HANG_S,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert re.search(r"\d+ periods, return -?\d", out.stdout), out.stdout
