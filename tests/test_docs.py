"""The documentation stands alone: README.md is a front page, every relative link in it and in
docs/*.md reaches a file (and a heading, where it names an anchor) of the repository, and nothing
a user reads points outside the checkout (``../shared``, ``reference/...``)."""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
README_MAX_LINES = 320
# What users and contributors read and run, the tests and their fixtures included (tests/fixtures).
STANDALONE = ("README.md", "Makefile", "pyproject.toml", "common", "pipeline", "model", "evaluation", "train",
              "conf", "docs", "infra", "perf", "tests")
OUTSIDE = re.compile(r"\.\./shared|(?<![\w./-])reference/")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```", re.S | re.M)


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped (word characters, spaces and
    hyphens kept), spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(page: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", page.read_text(encoding="utf-8")).splitlines():
        m = re.match(r"#{1,6} (.+)", line)
        if m:
            base = slug(m.group(1))
            n = seen.get(base, 0)
            seen[base] = n + 1
            out.add(base if n == 0 else f"{base}-{n}")  # GitHub numbers repeated headings
    return out


def links(page: Path) -> list[str]:
    return LINK.findall(FENCE.sub("", page.read_text(encoding="utf-8")))


def test_slug_follows_github():
    assert slug("Official inference vs the paper formulation (`official_inference` in conf/model/*.yaml)") \
        == "official-inference-vs-the-paper-formulation-official_inference-in-confmodelyaml"
    assert slug("Long videos: windowed inference (`window.*`)") == "long-videos-windowed-inference-window"


def test_pages_exist():
    assert len(PAGES) > 10, [p.name for p in PAGES]


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_relative_links_resolve(page):
    broken = []
    for target in links(page):
        if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto: ...: not ours to check
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            broken.append(f"{target}: no file {dest.relative_to(ROOT) if dest.is_relative_to(ROOT) else dest}")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            broken.append(f"{target}: no heading with anchor #{anchor} in {dest.name}")
        elif not dest.resolve().is_relative_to(ROOT):
            broken.append(f"{target}: outside the repository")
    assert not broken, f"{page.name}: " + "; ".join(broken)


def test_every_docs_page_is_reachable_from_the_readme():
    linked = {(ROOT / t.partition("#")[0]).resolve() for t in links(ROOT / "README.md")}
    assert not [p.name for p in PAGES[1:] if p.resolve() not in linked]


def test_readme_is_a_front_page():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= README_MAX_LINES
    assert "## Quick start" in text and "make run" in text and "make test" in text


def _tracked() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--", *STANDALONE], cwd=ROOT, capture_output=True,
                             check=True, timeout=60).stdout.decode()
        return [ROOT / f for f in out.split("\0") if f]
    except (OSError, subprocess.CalledProcessError):  # not a git checkout (a source archive): walk the tree
        return [p for name in STANDALONE for p in ([ROOT / name] if (ROOT / name).is_file()
                                                   else (ROOT / name).rglob("*")) if p.is_file()]


def test_nothing_points_outside_the_repository():
    found = []
    for path in _tracked():
        if not path.is_file() or path.suffix in {".png", ".jpg", ".npz", ".npy", ".gz"}:
            continue
        if path == Path(__file__).resolve():  # this file spells out what it looks for
            continue
        for n, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if OUTSIDE.search(line):
                found.append(f"{path.relative_to(ROOT)}:{n}: {line.strip()[:100]}")
    assert not found, "points outside the checkout (put what it needs in docs/):\n" + "\n".join(found)


def test_the_guard_sees_what_it_guards_against():
    assert OUTSIDE.search("see ../shared/design.md") and OUTSIDE.search("Protocol (``reference/metrics.md`` §2)")
    assert not OUTSIDE.search("docs/metrics.md §2") and not OUTSIDE.search("run_dir=/shared/runs/sm4rt")
