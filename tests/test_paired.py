"""Paired runs (studies/ensemble/paired.py) on the archived plane-strain ensemble and its members
run again with solver.keep_cut: real run records, no DEM."""
from __future__ import annotations

from pathlib import Path

import pytest

from studies import ensemble as E
from studies.ensemble import paired as P

ARCHIVE = Path(__file__).parents[1] / "studies" / "ensembles"


@pytest.fixture(scope="module")
def pbc():
    return E.Ensemble.load(ARCHIVE / "pbc")


def test_a_member_without_a_cut_is_the_same_run_with_keep_cut(pbc):
    """keep_cut acts only after a cut: the pairs of members whose reference run has no cut
    are the same run, bit for bit (every curve and the ε_q field), at a cost ratio of 1."""
    rows = P.pair_rows(pbc, P.setting_runs(ARCHIVE / "pbc-keep-cut"))
    uncut = [r for r in rows if r["cut_steps"] == 0]
    assert len(uncut) >= 2
    for r in uncut:
        assert r["same"] and r["ratio"] == 1.0 and r["rounds"] == r["rounds_setting"], r


def test_a_same_run_gets_the_leave_one_out_verdict_of_its_member(pbc):
    """Each setting run is judged against the ensemble without its pair: for a pair that
    is the same run, that is exactly the member's own leave-one-out verdict."""
    loo = {name: v for name, v in E.leave_one_out(pbc)}
    rows = [r for r in P.pair_rows(pbc, P.setting_runs(ARCHIVE / "pbc-keep-cut")) if r["same"]]
    assert rows
    for r in rows:
        v = loo[r["member"]]
        assert r["passed"] == v.passed and r["distance"] == pytest.approx(v.distance, rel=1e-12)


def test_the_sign_test_counts_only_pairs_that_differ(pbc):
    """The ensemble paired with itself: every pair the same, nothing to count, NO SAVING;
    made-up cheaper pairs are CHEAPER only when there are enough of them; ties (ratio 1)
    are not counted."""
    rows = P.pair_rows(pbc, dict(zip(pbc.members, map(Path, pbc.members.values()))))
    s = P.summary(rows)
    assert s["same"] == s["pairs"] == len(pbc.members) and s["p_cheaper"] == 1.0
    assert P.verdict_line(s).startswith("NO SAVING")
    fake = [dict(r, ratio=0.9) for r in rows]   # 14 of 14 cheaper (the same results or not)
    assert P.verdict_line(P.summary(fake)).startswith("CHEAPER")
    few = [dict(r, ratio=0.9) for r in rows[:3]] + rows[3:]   # p = 1/8
    assert P.verdict_line(P.summary(few)).startswith("NO SAVING")
    worse = [dict(r, ratio=1.1) for r in rows]
    assert P.verdict_line(P.summary(worse)).startswith("COSTLIER")


def test_only_finished_member_runs_are_paired(tmp_path):
    (tmp_path / "member-00").mkdir()   # started, not finished
    (tmp_path / "member-00" / "scene.toml").write_text("")
    (tmp_path / "notes").mkdir()
    assert P.setting_runs(tmp_path) == {}


def test_the_command_writes_the_tables_and_the_figure(tmp_path, capsys):
    assert P.main([str(ARCHIVE / "pbc"), str(ARCHIVE / "pbc-keep-cut"), "--out",
                   str(tmp_path / "p.md"), "--figure", str(tmp_path / "p.png")]) == 0
    md = (tmp_path / "p.md").read_text()
    assert md.startswith("# Paired runs") and "| member-13 |" in md and "NO SAVING" in md
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(SystemExit):
        P.main([str(ARCHIVE / "pbc")])   # folders come in pairs


def test_an_archived_variant_run_of_a_retired_key_still_reads_for_its_report(pbc, tmp_path):
    """A variant run made before its key was retired (secant-iterate: solver.secant = true,
    deleted 2026-12-24) keeps its verdict and cost: the report reads its records, not its
    scene; its scene is another scene (never a member, never run over), with no error."""
    import shutil
    from coupled.run_folder import read_today
    old = tmp_path / "secant-iterate"
    shutil.copytree(ARCHIVE / "pbc" / "variant" / "keep-cut", old)
    text = (old / "scene.toml").read_text()
    text = text.replace('secant = false', 'secant = true').replace(
        'secant_mode = "committed"', 'secant_mode = "iterate"').replace(
        'secant_floor = 0.2', 'secant_floor = 0.05')
    assert "secant = true" in text
    (old / "scene.toml").write_text(text)
    v = E.judge(old, pbc)
    want = E.judge(ARCHIVE / "pbc" / "variant" / "keep-cut", pbc)
    assert (v.passed, v.distance) == (want.passed, want.distance)
    assert E.run_cost(old)["dem_steps"] == E.run_cost(ARCHIVE / "pbc" / "variant" /
                                                      "keep-cut")["dem_steps"]
    assert read_today(text) == text   # refused today: compared as written
    from coupled.scene import load_scene
    assert not E._same_scene(old, load_scene(pbc.scene, pbc.overrides))
