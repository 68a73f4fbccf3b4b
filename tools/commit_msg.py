"""The commit-msg check: a subject reads ``area: what changed`` in at most 72 characters.

``area`` names the part of the project a commit touches (``rnn``, ``docs``, ``ci``,
``config/schema``; up to three words, as ``README, docs``); the numbers go in the body,
after a blank line. Git's own subjects (``Merge ...``, ``Revert "..."``) and
``fixup!`` / ``squash!`` / ``amend!`` subjects pass as they are. Run by pre-commit as a
commit-msg hook (``pre-commit install`` installs it), or by hand:
``python tools/commit_msg.py FILE`` or ``python tools/commit_msg.py -m "subject"``.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

MAX_SUBJECT_CHARS = 72
AREA = r"[\w./-]+(?:,? [\w./-]+){0,2}"
SHAPE = re.compile(rf"^{AREA}: \S")
GIT_MADE = ("Merge ", 'Revert "', "fixup! ", "squash! ", "amend! ")


def subject_of(message: str) -> str:
    """The first line that is neither empty nor a comment (git strips ``#`` lines)."""
    for line in message.splitlines():
        if line.strip() and not line.startswith("#"):
            return line.rstrip()
    return ""


def problem(subject: str) -> str | None:
    """Why the subject is refused, or None."""
    if subject.startswith(GIT_MADE):
        return None
    if not subject:
        return "the subject is empty"
    if len(subject) > MAX_SUBJECT_CHARS:
        return (
            f"the subject is {len(subject)} characters, at most {MAX_SUBJECT_CHARS}: "
            "put the details and the numbers in the body, after a blank line"
        )
    if not SHAPE.match(subject):
        return "the subject does not read 'area: what changed' (e.g. 'rnn: warm start kept')"
    return None


def main(argv: list[str]) -> int:
    if len(argv) == 2 and argv[0] == "-m":
        message = argv[1]
    elif len(argv) == 1:
        message = Path(argv[0]).read_text(encoding="utf-8")
    else:
        print("usage: commit_msg.py MESSAGE_FILE | -m SUBJECT", file=sys.stderr)
        return 2
    subject = subject_of(message)
    why = problem(subject)
    if why is None:
        return 0
    print(f"commit message refused: {why}\n  {subject[:100]}", file=sys.stderr)
    return 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
