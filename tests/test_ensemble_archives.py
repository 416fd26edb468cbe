"""Every committed ensemble archive (studies/ensembles/) re-judged by today's code gives the
report it holds, byte for byte: the command of its row in studies/ensembles/README.md, with
--out and --archive in a copy, runs nothing (every run is archived, and of the command's
scene) and writes the same ensemble.md; the paired tables of the keep_cut folders
(``python -m studies.ensemble.paired``) are the same too. Run records only: no DEM (~2 s
an archive); ``make test-fast`` re-judges default and pbc, the others are marked slow."""
from __future__ import annotations

import re
import shlex
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ARCHIVE = ROOT / "studies" / "ensembles"


def readme_commands() -> dict[str, list[str]]:
    """Archive folder -> the words after ``femxdem`` of the command in its README row."""
    out = {}
    for line in (ARCHIVE / "README.md").read_text().splitlines():
        m = re.match(r"\| `([\w-]+)/` \| `femxdem (ensemble [^`]+)`", line)
        if m:
            out[m[1]] = shlex.split(m[2])
    return out


def with_folders(words: list[str], out: Path, archive: Path) -> list[str]:
    words = list(words)
    for option, value in (("--out", out), ("--archive", archive)):
        words[words.index(option) + 1] = str(value)
    return words


@pytest.fixture
def no_runs(monkeypatch):
    """A run started would be a DEM run: refused."""
    def refuse(scene, folder, *a, **kw):
        raise AssertionError(f"re-judging an archive started a run: {folder}")
    monkeypatch.setattr("coupled.run.run_scene", refuse)
    monkeypatch.chdir(ROOT)   # the README's commands name the scenes from the project's root


def test_every_archive_with_a_report_has_its_command():
    reported = {p.parent.name for p in ARCHIVE.glob("*/ensemble.md")}
    assert reported and reported <= set(readme_commands()), reported - set(readme_commands())


FAST = ("default", "pbc")
"""The archives ``make test-fast`` re-judges (each ~2 s); the others run with the slow tests."""


@pytest.mark.parametrize("name", [pytest.param(p.parent.name, marks=() if p.parent.name in FAST
                                               else pytest.mark.slow)
                                  for p in sorted(ARCHIVE.glob("*/ensemble.md"))])
def test_an_archived_ensemble_gives_its_report_again(name, tmp_path, no_runs, capsys):
    from studies.cli import main
    shutil.copytree(ARCHIVE / name, tmp_path / "archive")
    words = with_folders(readme_commands()[name], tmp_path / "out", tmp_path / "archive")
    assert main(words) == 0
    said = capsys.readouterr().out
    assert "running" not in said and "resuming" not in said, said
    made, kept = tmp_path / "out" / "ensemble.md", ARCHIVE / name / "ensemble.md"
    assert made.read_bytes() == kept.read_bytes()


@pytest.mark.slow
@pytest.mark.parametrize("table", ["paired.md", "paired-kept-out.md"])
@pytest.mark.parametrize("base, setting", [("default", "default-keep-cut"),
                                           ("pbc", "pbc-keep-cut")])
def test_the_archived_paired_tables_are_given_again(base, setting, table, tmp_path, no_runs,
                                                    capsys):
    from studies.ensemble import paired
    kept_out = ["--kept-out"] if "kept-out" in table else []
    rel = Path("studies") / "ensembles"
    assert paired.main([*kept_out, str(rel / base), str(rel / setting),
                        "--out", str(tmp_path / table)]) == 0
    capsys.readouterr()
    assert (tmp_path / table).read_bytes() == (ARCHIVE / setting / table).read_bytes()
