"""``femxdem compare`` with the ensemble's verdict, on linear-elastic runs (no DEM): PASS exits
0 and FAIL 1, the report holds every quantity, the cost against the members and the figures
over the ensemble's envelope; without an ensemble there is no verdict (exit 2); a folder
that is no ensemble, or a candidate of another mesh, is refused with one line naming the
folder. And ``femxdem band``, retired, runs ``femxdem ensemble``.

The ensemble here is made by hand: four copies of one run with tolerances of 1 (% of the
peak, % strain, …) for every quantity — what is tested is the command, not the statistics
(tests/test_ensemble.py measures those, on synthetic and real DEM runs)."""
from __future__ import annotations

import json
import shutil
from dataclasses import asdict

import pytest

from studies.cli import main


def femx(capsys, *args):
    """``femxdem ARGS`` in this process (one import for all the tests): (exit code, stdout,
    stderr)."""
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err

LE = """
[scene]
name = "le"
[specimen]
elements = [1, 1, 1]
[material]
kind = "linear_elastic"
[loading]
axial_strain = 0.01
steps = 4
[outputs]
fields = ["displacement", "eps_q"]
every = 1
figures = false
vtk = false
"""


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """d/runs/{le, confined (another confining pressure), finer (another mesh)} and the
    ensemble d/ens of four copies of runs/le, recorded relative to d (as femxdem ensemble
    run from d records them)."""
    from coupled.run import run_scene
    from coupled.scene import load_scene
    from studies import ensemble as E
    d = tmp_path_factory.mktemp("compare")
    (d / "le.toml").write_text(LE)
    (d / "runs").mkdir()
    for name, over in (("le", {}), ("confined", {"loading.confining": 1.3e5}),
                       ("finer", {"specimen.elements": [1, 1, 2]})):
        s = run_scene(load_scene(d / "le.toml", over), d / "runs" / name, log=lambda m: None)
        assert s["completed"]
    members = {}
    for k in range(4):
        shutil.copytree(d / "runs" / "le", d / "ens" / E.member_name(k))
        members[E.member_name(k)] = f"ens/{E.member_name(k)}"
    runs = [E.read_quantities(d / f) for f in members.values()]
    names = E.deviations(runs[0], E.reference_of(runs))
    tol = {n: asdict(E.Tolerance(n, 0.2, 1.0, [0.0] * 4)) for n in names}
    E.Ensemble("le.toml", members, tol, E.divergence(runs),
               {n: E.run_cost(d / f) for n, f in members.items()}).save(d / "ens")
    return d


def test_a_pass_exits_0_and_the_report_draws_the_candidate_over_the_envelope(made, tmp_path,
                                                                           capsys):
    d = made
    out = tmp_path / "pass"
    code, stdout, err = femx(capsys, "compare", d / "ens" / "member-00", d / "runs" / "le",
                             "--ensemble", d / "ens", "--out", out)
    assert code == 0 and stdout.startswith("PASS: worst quantity"), stdout + err
    assert "cost / members' median" in stdout.splitlines()[1], stdout
    md = (out / "report.md").read_text()
    assert stdout.splitlines()[0] in md
    assert "(member-00 of the ensemble)" in md
    for label in ("σ_a curve, pre-peak (RMS)", "peak σ_a", "ε_q field, last step (RMS pointwise)",
                  "Newton rounds per load step", "DEM steps", "members' median (min–max)"):
        assert label in md, label
    for png in ("curves.png", "ensemble_curves.png", "ensemble_eps_q.png"):
        assert (out / png).stat().st_size > 10_000 and f"]({png})" in md, png
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64") == 3 and html.count("<table>") >= 3


def test_a_physics_change_fails_with_exit_1_and_the_ensemble_comes_before_a_band(made, tmp_path,
                                                                                 capsys):
    d = made
    code, out, err = femx(capsys, "compare", d / "ens" / "member-00", d / "runs" / "confined",
                          "--ensemble", d / "ens", "--band", d / "no-band-here",
                          "--out", tmp_path / "fail")
    assert code == 1 and out.startswith("FAIL: worst quantity"), out + err
    assert "**outside**" in (tmp_path / "fail" / "report.md").read_text()


def test_compare_without_an_ensemble_gives_no_verdict(made, tmp_path, capsys):
    d = made
    code, out, err = femx(capsys, "compare", d / "runs" / "le", d / "runs" / "confined",
                          "--out", tmp_path / "c")
    assert code == 2 and out.startswith("NO VERDICT"), out + err


def _moved(d, tmp_path):
    """ensemble.json alone in another folder: its members are not found."""
    (tmp_path / "moved").mkdir()
    shutil.copy(d / "ens" / "ensemble.json", tmp_path / "moved")
    return tmp_path / "moved"


@pytest.mark.parametrize("case,runs,ensemble,message", [
    ("no ensemble.json", ("le", "le"), lambda d, t: d / "runs",
     "--ensemble {e}: no ensemble.json there"),
    ("another mesh", ("finer", "finer"), lambda d, t: d / "ens",
     "--ensemble {e}: its members ({e}/member-00) have 8 Gauss points, the candidate "),
    ("members moved away", ("le", "le"), _moved,
     "--ensemble {e}: its member member-00 ({e}/member-00) is not found"),
    ("not a folder", ("le", "le"), lambda d, t: d / "le.toml",
     "--ensemble {e}: a file, not a folder"),
    ("no folder", ("le", "le"), lambda d, t: d / "nothere", "--ensemble {e}: folder not found"),
])
def test_a_bad_ensemble_is_refused_with_one_line_naming_the_folder(made, tmp_path, capsys,
                                                                   case, runs, ensemble,
                                                                   message):
    d = made
    e = ensemble(d, tmp_path)
    out = tmp_path / "c"
    code, stdout, err = femx(capsys, "compare", d / "runs" / runs[0], d / "runs" / runs[1],
                             "--ensemble", e, "--out", out)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("femxdem compare: error: ") and message.format(e=e) in lines[0], \
        lines[0]
    assert not out.exists() and stdout == ""


def test_band_is_retired_and_runs_the_ensemble(monkeypatch, capsys):
    """The note, then femxdem ensemble with the band's arguments: 4 members by default, the
    realizations, steps and overrides passed through, the ensemble's other defaults."""
    from studies import cli
    seen = []
    monkeypatch.setattr(cli, "_cmd_ensemble", lambda args: seen.append(args) or 0)
    assert cli.main(["band", "s.toml", "--out", "runs/b", "--steps", "3", "--realizations", "2",
                     "--set", "solver.rtol_force=0.02"]) == 0
    (a,) = seen
    assert (a.scene, a.out, a.members, a.steps, a.realizations, a.set) == \
        ("s.toml", "runs/b", 4, 3, 2, ["solver.rtol_force=0.02"])
    assert (a.extra, a.checks, a.power) == (2, False, False)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "retired in favour of femxdem ensemble" in err, err
    assert cli.main(["band", "s.toml", "--out", "b", "--members", "6"]) == 0
    assert seen[-1].members == 6


def test_members_recorded_relative_to_another_folder_are_found_beside_ensemble_json(made):
    """femxdem ensemble records its members as it was given --out (relative to where it ran):
    read from elsewhere, they are found in the ensemble's folder by name."""
    from studies.ensemble.compare import load_ensemble
    ens = load_ensemble(made / "ens")
    recorded = json.loads((made / "ens" / "ensemble.json").read_text())["members"]
    assert recorded["member-00"] == "ens/member-00"
    assert ens.members == {n: str(made / "ens" / n) for n in recorded}
