"""``femxdem report``: on a tiny real coupled run (one element, 60-particle RVEs, 3 CTC steps),
the band estimator on analytic fields, the results.md block, a bad folder."""
from __future__ import annotations

import numpy as np
import pytest

TINY = """
[scene]
name = "tiny-ctc"
[specimen]
size = [0.05, 0.05, 0.05]
elements = [1, 1, 1]
[rve]
particles = 60
void_ratio = 0.62
seed = 4
[loading]
test = "ctc"
axial_strain = 0.006
steps = 3
[parallel]
backend = "serial"
[outputs]
fields = ["displacement", "eps_q", "eps_v", "stress", "mean_rotation", "fabric_anisotropy"]
every = 1
checkpoint_every = 2
vtk = false
figures = false
log = false
"""

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, packing_cache):
    """A real coupled run, then its report with results.md holding older text."""
    from coupled.run import run_scene
    from coupled.scene import scene_from_text
    from studies.cli import packing_provider
    from studies.report import report
    d = tmp_path_factory.mktemp("report")
    run_scene(scene_from_text(TINY), d / "run", packing_provider(log=lambda m: None),
              log=lambda m: None)
    docs = d / "docs"
    docs.mkdir()
    (docs / "results.md").write_text("# Results\n\nearlier text stays.\n")
    r = report([d / "run"], docs / "section4", results_md=docs / "results.md", log=lambda m: None)
    return d, r


def test_report_files_tables_findings_and_figures(tiny):
    d, r = tiny
    out = d / "docs" / "section4"
    md = (out / "report.md").read_text()
    page = (out / "report.html").read_text()
    for text in (md, page):
        assert "The paper's numbers and this project's" in text
        assert "Qualitative findings of the paper, checked" in text
        assert "CTC peak σ_a" in text and "311 kPa" in text
        assert "PBC peak above the CTC peak" in text and "not run" in text
        assert "Particle rotation concentrates in the bands" in text
    assert "| quantity | paper | source (Guo & Zhao 2016) | this project (run) |" in md
    assert "<table>" in page and 'src="data:image/png;base64,' in page
    assert 'src="figures/' not in page  # self-contained
    # one element has no layer away from the platens: the report says which points it took
    assert "fewer than 3 element layers" in md
    # runs checkpoint their last step: the force chains are those of the final state
    assert "RVE states of step 3." in md
    names = {f.name for f in r["figures"]}
    assert {"stress_strain_ctc.png", "tiny-ctc_points.png", "tiny-ctc_band.png",
            "tiny-ctc_microstructure.png"} <= names
    for f in r["figures"]:
        data = f.read_bytes()
        assert data.startswith(PNG) and len(data) > 5000, f
        assert f"](figures/{f.name})" in md
    ref = r["references"][0]
    assert ref["path"] == "ctc" and (out / "rve_reference" / "ctc" / "rve_test.nc").exists()
    assert ref["axial_strain"][-1] == pytest.approx(0.006, rel=0.05)


def test_second_report_reuses_the_rve_reference_and_replaces_the_block(tiny):
    from studies.report import MARK_BEGIN, MARK_END, report
    d, _ = tiny
    docs = d / "docs"
    nc = docs / "section4" / "rve_reference" / "ctc" / "rve_test.nc"
    before = nc.stat().st_mtime_ns
    r = report([d / "run"], docs / "section4", results_md=docs / "results.md",
               log=lambda m: None)
    assert r["references"][0]["cached"] and nc.stat().st_mtime_ns == before
    text = (docs / "results.md").read_text()
    assert text.startswith("# Results\n\nearlier text stays.\n")
    assert text.count(MARK_BEGIN) == 1 and text.count(MARK_END) == 1
    block = text[text.index(MARK_BEGIN):text.index(MARK_END)]
    assert "## Section 4 report" in block  # headings one level down inside results.md
    imgs = [line.split("](")[1].rstrip(")") for line in block.splitlines() if line.startswith("![")]
    assert imgs and all(i.startswith("section4/figures/") for i in imgs)
    assert all((docs / i).exists() for i in imgs)


def _synthetic(dip_deg, test):
    from studies.report import fit_band
    g = np.stack(np.meshgrid(np.linspace(0, 0.05, 21), np.linspace(0, 0.05, 21),
                             np.linspace(0, 0.1, 41), indexing="ij"), -1).reshape(-1, 3)
    d = np.radians(dip_deg)
    n = np.array([np.sin(d), 0.0, np.cos(d)])          # a plane dipping towards +x
    dist = (g - [0.025, 0.025, 0.05]) @ n
    eps_q = 0.02 + 0.3 * np.clip(1 - np.abs(dist) / 0.004, 0, None)
    return fit_band(g, eps_q, test)


@pytest.mark.parametrize("dip", [45.0, 60.0])
def test_band_estimator_finds_an_analytic_plane(dip):
    b = _synthetic(dip, "pbc")
    assert b["dip"] == pytest.approx(dip, abs=0.5)
    assert b["angle_to_minor"] == pytest.approx(dip, abs=0.5)       # PBC: to x
    assert not b["diffuse"] and b["planarity"] < 0.1
    assert _synthetic(dip, "ctc")["angle_to_minor"] == pytest.approx(dip, abs=0.5)
    assert _synthetic(dip, "cte")["angle_to_minor"] == pytest.approx(90 - dip, abs=0.5)


def test_band_estimator_calls_a_uniform_field_diffuse():
    from studies.report import fit_band
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 0.05, (200, 3))
    assert fit_band(xyz, 0.05 + 0.01 * rng.uniform(size=200), "cte")["diffuse"]


def test_folder_without_results_is_refused_by_name(tmp_path, capsys):
    from studies.cli import main
    empty = tmp_path / "not_a_run"
    empty.mkdir()
    assert main(["report", str(empty), "--out", str(tmp_path / "rep")]) == 2
    err = capsys.readouterr().err
    assert "femxdem report: error:" in err and str(empty) in err and "results.nc" in err
    assert not (tmp_path / "rep" / "report.md").exists()


def _fake(test, weak=False, peak=3e5, peak_strain=0.02, vmin=3e4, max_eps_q=0.3, diffuse=False):
    from types import SimpleNamespace
    from studies.report import RunReport
    run = SimpleNamespace(test=test, weak=weak, shape="cube", label=f"{'weak_' * weak}{test}")
    rr = RunReport(run, {"peak": peak, "peak_strain": peak_strain, "min": vmin,
                         "softening": 0.2, "final": peak})
    rr.stats = {"max": max_eps_q, "max_over_median": 1.5 if diffuse else 4.0}
    rr.band = {"diffuse": diffuse}
    rr.rotation = {"inside": 0.2, "rest": 0.05, "ratio": 4.0, "max": 0.3}
    return rr


def test_findings_read_the_numbers():
    from studies.report import findings
    runs = [_fake("ctc", peak=3.1e5, peak_strain=0.025), _fake("pbc", peak=4.1e5, peak_strain=0.015),
            _fake("cte", max_eps_q=0.1, diffuse=True),
            _fake("ctc", weak=True, peak=2.9e5), _fake("pbc", weak=True, peak=4.3e5)]
    f = findings(runs)
    assert f[0].count("holds") == 1 and "does not hold" not in f[0]          # PBC vs CTC
    assert "holds" in f[1] and "does not hold" not in f[1]                   # CTE diffuse
    assert "does not hold" in f[2] and "CTE not run" in f[2]                # weak PBC higher
    assert "not applicable" in f[3] and "holds" in f[3]                      # CTE has no band
    only_pbc = findings([_fake("pbc")])
    assert "not run (no uniform CTC cube)" in only_pbc[0]
    assert "not run (no uniform CTE cube)" in only_pbc[1]
