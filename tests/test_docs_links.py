"""The documentation's links hold: every relative link and image in README.md and
docs/**/*.md points to a file that exists, every #anchor to a heading of its target (as
GitHub slugs headings), no link leaves the repository or reaches into ../shared/, and
docs/results.md stays a results page (at most 400 lines). No DEM, no install: plain text.
"""
from __future__ import annotations

import re
import sys
import unicodedata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Targets another branch is writing right now. A link to one of these may point to a file
# that does not exist yet on this branch; every other missing target fails. Remove an
# entry once its page is merged.
PENDING: set[str] = set()

RESULTS_MAX_LINES = 400

# GitHub's heading anchors (github-slugger, script/generate-regex): lowercase, then drop
# every character of these Unicode general categories except " " and "-", then each
# space -> "-". Letters (σ, ε, µ, Δ → δ), marks, decimal digits and "_" are kept; "×"
# (a math symbol), "–" (a dash), "₀", "²" (other numbers) and all punctuation go.
_DROPPED = {"No",                                  # other numbers: ₀ ² ½
            "Pe", "Pf", "Pi", "Ps", "Po", "Pd",   # punctuation but connectors (_)
            "Sm", "Sc", "Sk", "So",                # symbols: × ≤ → ° $ ^
            "Cc", "Cf", "Co", "Cn",                # control, format, private, unassigned
            "Zs", "Zl", "Zp"}                      # separators (but the plain space)


def _inline_text(md: str) -> str:
    """The text GitHub renders for a heading's inline Markdown (what its slug is made of)."""
    s = re.sub(r"\s+#+\s*$", "", md.strip())                 # closing #s
    s = re.sub(r"!\[([^\]]*)\]\([^)]*\)", r"\1", s)           # images: their alt text
    s = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", s)            # links: their text
    s = re.sub(r"<[^>]+>", "", s)                              # inline HTML tags
    parts = re.split(r"(`+)(.*?)\1", s)                        # code spans kept verbatim
    out = []
    for i, part in enumerate(parts):
        if i % 3 == 2:
            out.append(part)
        elif i % 3 == 0:
            part = re.sub(r"\\([!-/:-@\[-`{-~])", r"\1", part)  # backslash escapes
            part = re.sub(r"(\*\*|__)(.+?)\1", r"\2", part)      # strong
            part = re.sub(r"(?<![\w*])\*(?!\s)(.+?)(?<!\s)\*(?![\w*])", r"\1", part)
            part = re.sub(r"(?<!\w)_(?!\s)(.+?)(?<!\s)_(?!\w)", r"\1", part)
            out.append(part)
    return "".join(out)


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading (without the -1, -2 of repeated headings)."""
    text = _inline_text(heading).lower()
    kept = (c for c in text
            if c in " -" or unicodedata.category(c) not in _DROPPED)
    return "".join(kept).replace(" ", "-")


_FENCE = re.compile(r"^\s{0,3}(```|~~~)")


def _prose_lines(text: str):
    """(line number, line) outside fenced code blocks."""
    fence = None
    for n, line in enumerate(text.splitlines(), 1):
        m = _FENCE.match(line)
        if m:
            if fence is None:
                fence = m.group(1)
            elif m.group(1) == fence:
                fence = None
            continue
        if fence is None and not line.startswith("    "):
            yield n, line


def anchors(path: Path) -> set[str]:
    """Every anchor of a Markdown file: its headings' slugs (repeats get -1, -2, as on
    GitHub) and explicit <a name=…>/id=… anchors."""
    seen: dict[str, int] = {}
    out = set()
    for _, line in _prose_lines(path.read_text(encoding="utf-8")):
        m = re.match(r"^\s{0,3}#{1,6}\s+(.*)$", line)
        if m:
            base = github_slug(m.group(1))
            slug = base if base not in seen else f"{base}-{seen[base]}"
            seen[base] = seen.get(base, 0) + 1
            out.add(slug)
        out.update(re.findall(r"<a\s+(?:name|id)=\"([^\"]+)\"", line))
    return out


_LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def links(path: Path):
    """(line number, target) of every inline link and image outside code."""
    for n, line in _prose_lines(path.read_text(encoding="utf-8")):
        line = re.sub(r"(`+).*?\1", "", line)                  # not in code spans
        for m in _LINK.finditer(line):
            yield n, m.group(1)


def doc_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def _relative(target: str) -> bool:
    return not re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*:", target) and not target.startswith("//")


def broken_links(files) -> list[str]:
    problems = []
    for md in files:
        where = md.relative_to(ROOT)
        for n, target in links(md):
            if not _relative(target):
                continue
            if "../shared/" in target or target.startswith("shared/"):
                problems.append(f"{where}:{n}: {target}: links to ../shared/ are forbidden")
                continue
            path, _, anchor = target.partition("#")
            dest = (md.parent / path).resolve() if path else md.resolve()
            try:
                rel = dest.relative_to(ROOT).as_posix()
            except ValueError:
                problems.append(f"{where}:{n}: {target}: leaves the repository")
                continue
            if not dest.exists():
                if rel not in PENDING:
                    problems.append(f"{where}:{n}: {target}: no such file ({rel})")
                continue
            if anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                problems.append(f"{where}:{n}: {target}: no heading #{anchor} in {rel}")
    return problems


# ---------------------------------------------------------------------------- the slug


@pytest.mark.parametrize("heading, slug", [
    # real headings of this repository's pages
    ("The ensemble verdict (issue 21)", "the-ensemble-verdict-issue-21"),
    ("keep_cut by pairs", "keep_cut-by-pairs"),
    ("[solver]", "solver"),
    ("Paired runs: a setting that acts only from some event on",
     "paired-runs-a-setting-that-acts-only-from-some-event-on"),
    ("The default scene (`make run`)", "the-default-scene-make-run"),
    ("RVE engine (`.venv/bin/python studies/bench_rve.py`)",
     "rve-engine-venvbinpython-studiesbench_rvepy"),
    ("Plane strain (1 × 1 × 2, packing seed 3): 6 members, 2 kept out",
     "plane-strain-1--1--2-packing-seed-3-6-members-2-kept-out"),
    ("Packing preparation: seeds reaching e₀", "packing-preparation-seeds-reaching-e"),
    ("Newton–Raphson (`Solver`)", "newtonraphson-solver"),
    ("Section 4 report: strain localization (Guo & Zhao 2016, Figs. 6–14)",
     "section-4-report-strain-localization-guo--zhao-2016-figs-614"),
    ("Kind `rve_solve` — one row per RVE solve (coupled log rve_log.h5, batch datasets)",
     "kind-rve_solve--one-row-per-rve-solve-coupled-log-rve_logh5-batch-datasets"),
    ("Re-run and archived (2026-12-22): the tolerance is itself a draw",
     "re-run-and-archived-2026-12-22-the-tolerance-is-itself-a-draw"),
    # Greek letters and µ are letters and stay; Δ lowercases to δ
    ("σ_a and ε_q at 5 µm, Δ²", "σ_a-and-ε_q-at-5-µm-δ"),
    ("**Bold** and *em* text", "bold-and-em-text"),
])
def test_github_slug(heading, slug):
    assert github_slug(heading) == slug


def test_repeated_headings_get_numbered_anchors(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("# Runs\n\n## Runs\n\n```\n# not a heading\n```\n\n### Runs\n")
    assert anchors(page) == {"runs", "runs-1", "runs-2"}


def test_the_checker_finds_what_is_broken(tmp_path, monkeypatch):
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    (tmp_path / "docs").mkdir()
    (tmp_path / "docs" / "a.md").write_text("# A page\n\n## Its part\n")
    page = tmp_path / "docs" / "b.md"
    page.write_text("[ok](a.md#its-part) [anchor](a.md#nope) [file](c.md) "
                    "![img](figures/x.png) [web](https://example.org/x.md) "
                    "[shared](../../shared/x.md) "
                    "[out](../../elsewhere.md) `[code](c.md)`\n")
    found = "\n".join(broken_links([page]))
    assert "a.md#nope" in found and "c.md: no such file" in found
    assert "figures/x.png" in found
    assert "../shared/" in found and "leaves the repository" in found
    assert "its-part" not in found and "example.org" not in found
    assert sum("c.md" in p for p in found.splitlines()) == 1   # not the one in code


# ---------------------------------------------------------------------------- the docs


def test_every_relative_link_and_image_points_to_something_that_exists():
    problems = broken_links(doc_files())
    assert not problems, "broken links:\n" + "\n".join(problems)



def test_results_page_is_short():
    n = len((ROOT / "docs" / "results.md").read_text(encoding="utf-8").splitlines())
    assert n <= RESULTS_MAX_LINES, f"docs/results.md has {n} lines (at most {RESULTS_MAX_LINES})"
