"""README.md, CONTRIBUTING.md, CHANGELOG.md and docs/ stand alone: every relative link (and
image) resolves to a file inside the repository, every #anchor to a heading of its target,
nothing points at the project's private notes, and no page cites an issue number."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [
    *(ROOT / name for name in ("README.md", "CONTRIBUTING.md", "CHANGELOG.md")),
    *sorted((ROOT / "docs").rglob("*.md")),
]
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)
EXTERNAL = ("http://", "https://", "mailto:")


def links(page: Path) -> list[str]:
    text = FENCE.sub("", page.read_text())  # code blocks hold no links
    return LINK.findall(text)


def heading_anchors(page: Path) -> set[str]:
    """GitHub's anchors: lower case, punctuation dropped (but - and _), spaces to -."""
    text = FENCE.sub("", page.read_text())
    out = set()
    for title in re.findall(r"^#+\s+(.+?)\s*$", text, re.M):
        slug = re.sub(r"[^\w\- ]", "", title.strip().lower().replace("`", ""))
        out.add(slug.replace(" ", "-"))
    return out


def test_the_pages_have_links():
    assert len(PAGES) >= 3
    assert sum(len(links(p)) for p in PAGES) >= 10


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_resolves_inside_the_repository(page):
    for target in links(page):
        if target.startswith(EXTERNAL):
            continue
        path_part, _, anchor = target.partition("#")
        resolved = (page.parent / path_part).resolve() if path_part else page
        assert resolved.is_relative_to(ROOT), f"{page.name}: {target} leaves the repository"
        assert resolved.exists(), f"{page.name}: {target} does not exist"
        assert "shared" not in resolved.relative_to(ROOT).parts, f"{page.name}: {target}"
        if anchor:
            assert anchor in heading_anchors(resolved), f"{page.name}: no heading #{anchor}"


SHIPPED = [
    *PAGES,
    *sorted(ROOT.glob("iiwa_coop/**/*.py")),
    *sorted(ROOT.glob("scenarios/*.yaml")),
    *sorted(ROOT.glob("sweeps/*.yaml")),
    *sorted(ROOT.glob("assets/**/*.md")),
    *sorted(ROOT.glob("benchmarks/*.py")),
    *sorted(ROOT.glob("examples/*.py")),
]


def test_no_shipped_file_mentions_the_private_notes():
    """What a clone has points to docs/, never to notes that only the authors had."""
    assert len(SHIPPED) > 60
    for path in SHIPPED:
        text = path.read_text()
        assert "shared/" not in text and "NOTES.md" not in text and "DESIGN.md" not in text, path


ISSUE_NUMBER = re.compile(r"\b[Ii]ssues? #?\d+|\(#\d+\)|(?<![\w&/])#\d+\b")


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_no_page_cites_an_issue_number(page):
    """Readers outside the project cannot look up "issue 13": a page says what it means."""
    assert ISSUE_NUMBER.findall(page.read_text()) == []


def test_the_issue_pattern_finds_issue_numbers():
    sample = "as issue 13 asked, Issue 9's target, issues 14, (#9), see #12; not #citing, x#1"
    assert ISSUE_NUMBER.findall(sample) == ["issue 13", "Issue 9", "issues 14", "(#9)", "#12"]


def test_the_link_pattern_finds_links_and_images():
    sample = 'see [a](docs/a.md#x) and ![b](b.png "t") and [c](https://e.org), `[d](e)`'
    assert LINK.findall(sample) == ["docs/a.md#x", "b.png", "https://e.org", "e"]
