"""The commit-msg hook (tools/commit_msg.py) passes ``area: what changed`` subjects of at
most 72 characters and refuses the rest, with a reason."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

from commit_msg import MAX_SUBJECT_CHARS, main, problem, subject_of  # noqa: E402

GOOD = [
    "rnn: warm start kept across periods",
    "config/schema: one docstring per key",
    "README, docs: the reference moved to docs/",
    "ci: build the API reference",
    "a" * 20 + ": " + "b" * (MAX_SUBJECT_CHARS - 22),  # exactly 72 characters
    "Merge branch 'docs'",
    'Revert "rnn: warm start kept across periods"',
    "fixup! rnn: warm start kept",
]
BAD = [
    ("", "empty"),
    ("a" * 20 + ": " + "b" * (MAX_SUBJECT_CHARS - 21), "73 characters"),
    ("Fixed the bug", "area: what changed"),
    ("rnn:no space after the colon", "area: what changed"),
    ("rnn : a space before it", "area: what changed"),
    (": no area", "area: what changed"),
    ("one two three four: too many words for an area", "area: what changed"),
    ("rnn: ", "area: what changed"),
]


@pytest.mark.parametrize("subject", GOOD)
def test_a_good_subject_passes(subject):
    assert problem(subject) is None
    assert main(["-m", subject]) == 0


@pytest.mark.parametrize(("subject", "why"), BAD)
def test_a_bad_subject_is_refused_with_the_reason(subject, why, capsys):
    assert why in (problem(subject) or "")
    assert main(["-m", subject]) == 1
    assert "refused" in capsys.readouterr().err


def test_the_subject_is_the_first_line_git_keeps(tmp_path):
    """Git strips comment lines and leading blank ones; the body is not the subject."""
    message = "# Please enter the commit message\n\nrnn: kept\n\n" + "x" * 200 + "\n"
    assert subject_of(message) == "rnn: kept"
    path = tmp_path / "COMMIT_EDITMSG"
    path.write_text(message)
    assert main([str(path)]) == 0


@pytest.mark.e2e
def test_the_hook_runs_as_pre_commit_calls_it(tmp_path):
    """``python tools/commit_msg.py FILE``: exit 1 and one line to stderr for a long subject."""
    path = tmp_path / "COMMIT_EDITMSG"
    path.write_text("schema: " + "word " * 20 + "\n")
    out = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "commit_msg.py"), str(path)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 1
    assert "at most 72" in out.stderr
