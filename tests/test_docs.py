"""The front page and the docs stay in step with the tree: README.md is at most `README_MAX_LINES` lines,
every relative link in README.md and docs/**/*.md resolves, and the README's Layout section names every
module of ``effgrasp/`` (``__init__.py`` excepted) and no module that is gone."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
README_MAX_LINES = 120
MARKDOWN_FILES = [README, *sorted((REPO / "docs").rglob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")  # [text](target): inline Markdown links
MODULE_PATH = re.compile(r"effgrasp/[\w/]+\.py")


def relative_links(markdown: str) -> list[str]:
    """The link targets of ``markdown`` that point into the repository (no URL scheme, no pure anchor)."""
    targets = LINK.findall(markdown)
    return [t for t in targets if not re.match(r"^[a-z][a-z0-9+.-]*:", t) and not t.startswith("#")]


def heading_anchor(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    """The anchors of every heading of the Markdown file ``path``."""
    return {heading_anchor(line.lstrip("#")) for line in path.read_text().splitlines() if line.startswith("#")}


def layout_section(markdown: str) -> str:
    """The text of the README's ``## Layout`` section (up to the next ``## `` heading)."""
    match = re.search(r"^## Layout\n(.*?)(?=^## |\Z)", markdown, flags=re.S | re.M)
    assert match, "README.md has no '## Layout' section"
    return match.group(1)


def package_modules() -> set[str]:
    """Every module file of the package, as ``effgrasp/<path>.py``, ``__init__.py`` excluded."""
    return {p.relative_to(REPO).as_posix() for p in (REPO / "effgrasp").rglob("*.py") if p.name != "__init__.py"}


def test_readme_is_a_front_page():
    lines = README.read_text().splitlines()
    assert len(lines) <= README_MAX_LINES, (
        f"README.md has {len(lines)} lines (at most {README_MAX_LINES}): move text to a docs/ page")


@pytest.mark.parametrize("path", MARKDOWN_FILES, ids=lambda p: p.relative_to(REPO).as_posix())
def test_relative_links_resolve(path):
    broken = []
    for target in relative_links(path.read_text()):
        file_part, _, anchor = target.partition("#")
        resolved = (path.parent / file_part).resolve()
        if not resolved.exists():
            broken.append(f"{target} (no such file: {resolved.relative_to(REPO) if resolved.is_relative_to(REPO) else resolved})")
        elif anchor and resolved.suffix == ".md" and anchor not in anchors(resolved):
            broken.append(f"{target} (no heading with anchor #{anchor})")
    assert not broken, f"{path.relative_to(REPO)}: broken links: " + "; ".join(broken)


def test_layout_names_every_module_and_no_gone_one():
    named = set(MODULE_PATH.findall(layout_section(README.read_text())))
    modules = package_modules()
    missing, gone = sorted(modules - named), sorted(named - modules)
    assert not missing, ("README.md's Layout section does not name " + ", ".join(missing)
                         + ": add one line per module ('effgrasp/<path>.py  what it does')")
    assert not gone, "README.md's Layout section names modules that no longer exist: " + ", ".join(gone)


def test_the_link_checker_sees_a_broken_link_and_an_anchor(tmp_path):
    """The helpers themselves: a relative link is found, URLs and pure anchors are not; anchors follow
    GitHub's rule (the headings of docs/ rely on it)."""
    text = "[a](docs/x.md#part-one) [b](https://example.org) [c](#top) [d](../weights/README.md)"
    assert relative_links(text) == ["docs/x.md#part-one", "../weights/README.md"]
    assert heading_anchor(" Scale: `rescale=auto`") == "scale-rescaleauto"
    assert heading_anchor(" Camera frame (the detector's metric output)") == "camera-frame-the-detectors-metric-output"
