"""The measured band (studies/band.py) and the compare verdict, on real small runs."""
from __future__ import annotations

import json

import pytest

from conftest import femx
from test_coupled_run import scene

pytestmark = pytest.mark.requires_yade


def test_band_records_its_members_and_pairs(band):
    d, _ = band
    b = json.loads((d / "band" / "band.json").read_text())
    assert set(b["members"]) == {"reference", "rtol_force-3%", "anderson-1"}
    assert len(b["pairs"]) == 3
    worst = max(p[2]["max_of_peak"] for p in b["pairs"])
    assert b["band"]["max_of_peak"] == worst and 0 <= worst < 0.2
    assert all(c["dem_steps"] > 0 and c["worker_seconds"] > 0 for c in b["costs"].values())
    # the members differ only in what they say: the scene each ran
    ref = (d / "band" / "reference" / "scene.toml").read_text()
    tight = (d / "band" / "rtol_force-3%" / "scene.toml").read_text()
    diff = [a for a, b_ in zip(ref.splitlines(), tight.splitlines()) if a != b_]
    assert len(diff) == 1 and diff[0].startswith("rtol_force")


def test_a_member_passes_and_an_outlier_fails_with_exit_1(band, tmp_path):
    d, sc = band
    member = d / "band" / "anderson-1"
    r = femx("compare", d / "band" / "reference", member, "--band", d / "band",
             "--out", tmp_path / "pass")
    assert r.stdout.startswith("PASS"), r.stdout
    # every member is within its own band, the reference included (the distance is symmetric)
    for name in ("reference", "rtol_force-3%"):
        r = femx("compare", d / "band" / "reference", d / "band" / name, "--band", d / "band",
                 "--out", tmp_path / f"self-{name}")
        assert r.stdout.startswith("PASS"), r.stdout
    # another confining pressure is another experiment: far outside the band
    out = tmp_path / "outlier"
    femx("run", sc, "--set", "loading.confining=2e5", "--out", out)
    r = femx("compare", d / "band" / "reference", out, "--band", d / "band",
             "--out", tmp_path / "fail", ok=False)
    assert r.returncode == 1 and r.stdout.startswith("FAIL"), r.stdout + r.stderr
    assert "band" in (tmp_path / "fail" / "report.md").read_text()


def test_compare_without_a_band_gives_no_verdict(band, tmp_path):
    d, _ = band
    r = femx("compare", d / "band" / "reference", d / "band" / "anderson-1",
             "--out", tmp_path / "c", ok=False)
    assert r.returncode == 2 and r.stdout.startswith("NO VERDICT")


def test_noise_of_a_real_rve_scene_is_positive_finite_and_below_the_tolerance(tmp_path,
                                                                              packing_cache):
    """σ̂ measured on real 60-particle RVEs (restore updates) at the stalled Newton tails,
    at most once a step; a stagnation exit commits no state outside rtol + k·σ̂."""
    out = tmp_path / "run"
    femx("run", scene(tmp_path, steps=3, strain=0.006), "--set", "solver.noise_every=1",
         "--set", "rve.update=restore", "--out", out)
    s = json.loads((out / "summary.json").read_text())
    hist = s["noise"]["history"]
    assert hist and len({k for k, _ in hist}) == len(hist), hist
    sv = s["scheme"]["solver"]
    rtol = sv["rtol_force"]
    assert all(0 < v < rtol for _, v in hist), hist
    band = rtol + min(sv["noise_k"] * max(v for _, v in hist), sv["noise_cap"] * rtol)
    assert all(r[-1] <= band for r in s["newton_residuals"]), (band, s["newton_residuals"])
