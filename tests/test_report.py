"""``femxdem report``: on a tiny real coupled run (one element, 60-particle RVEs, 3 CTC steps),
the band estimator on analytic fields, the results.md block, a bad folder, the Markdown→HTML
page and the colour-bar ticks."""
from __future__ import annotations

import base64
import struct

import numpy as np
import pytest

from scenes import dem_scene

TINY = dem_scene("tiny-ctc", 0.006, 3, loading={"test": "ctc"},
                 fields=("displacement", "eps_q", "eps_v", "stress", "mean_rotation",
                         "fabric_anisotropy"),
                 outputs={"every": 1, "checkpoint_every": 2, "vtk": False, "figures": True,
                          "log": False})

PNG = b"\x89PNG\r\n\x1a\n"


def png_size(data: bytes) -> tuple[int, int]:
    """Width and height from a PNG's IHDR chunk (the first chunk of a valid PNG)."""
    assert data.startswith(PNG) and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def run_numbers(run_dir):
    """The run's own numbers, read from results.nc without the report's code."""
    import xarray as xr
    with xr.open_dataset(run_dir / "results.nc", engine="h5netcdf") as ds:
        sa, ea = ds.axial_stress.values, ds.axial_strain.values
        e = ds.field_eps_q.values[-1]
    i = int(np.argmax(sa))
    return {"peak": f"{sa[i] / 1e3:.0f} kPa", "peak_strain": f"{100 * ea[i]:.2f} %",
            "final": f"{sa[-1] / 1e3:.0f} kPa", "max_eps_q": f"{e.max():.3f}",
            "max_over_median": f"{e.max() / np.median(e):.2f}", "final_strain": ea[-1]}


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
    # the contours the run rendered (coupled/figures.py), copied, captioned with their ε_a
    assert {"tiny-ctc_eps_q_step00003.png", "tiny-ctc_rotation_x_step00003.png",
            "tiny-ctc_rotation_y_step00003.png"} <= names
    assert "ε_q on the outer faces and vertical slices, step 3, ε_a = 0.60 % " \
           "(rendered by the run)" in md
    assert md.count("](figures/") == len(r["figures"])  # every figure, once, nothing else
    for f in r["figures"]:
        data = f.read_bytes()
        assert data.startswith(PNG) and len(data) > 5000, f
        w, h = png_size(data)
        assert w >= 400 and h >= 300, (f, w, h)
        assert f"](figures/{f.name})" in md
        # embedded in the page: exactly this file's bytes
        assert base64.b64encode(data).decode() in page, f
    assert page.count('src="data:image/png;base64,') == len(r["figures"])
    assert page.count("<figure>") == len(r["figures"])
    ref = r["references"][0]
    assert ref["path"] == "ctc" and (out / "rve_reference" / "ctc" / "rve_test.nc").exists()
    assert ref["axial_strain"][-1] == pytest.approx(0.006, rel=0.05)
    assert "`rve_reference/ctc/`" in md and "pure-RVE reference as open circles" in md


def test_report_tables_hold_the_numbers_of_the_run(tiny):
    d, r = tiny
    out = d / "docs" / "section4"
    md = (out / "report.md").read_text()
    page = (out / "report.html").read_text()
    n = run_numbers(d / "run")
    # the runs table: one row, the run's numbers (one element: no band, no angles)
    row = (f"| tiny-ctc | CTC | cube | no | {n['peak']} | {n['peak_strain']} | {n['final']} | "
           f"{n['max_eps_q']} | {n['max_over_median']} | – | – | yes |")
    assert row in md
    # the paper table: the paper's value beside the run's
    assert f"| CTC peak σ_a | 311 kPa | §4.1, Fig. 6 (cube) | {n['peak']} (tiny-ctc) |" in md
    assert (f"| CTC maximum ε_q, final stage | 0.33 (inner centre; 0.21 on the surface) | "
            f"§4.2, Fig. 8(a) | {n['max_eps_q']} at \\|ε_a\\| = "
            f"{100 * abs(n['final_strain']):.1f} % (tiny-ctc) |") in md
    assert "| PBC peak σ_a | 411 kPa | §4.1, Fig. 6 | not run |" in md
    # the HTML renders the three tables (paper, runs, ε_q statistics) with those cells
    assert md.count("\n|---|") == 3 and page.count("<table>") == 3
    assert "<th>peak σ_a</th>" in page and "<td>tiny-ctc</td>" in page
    assert f"<td>{n['peak']} (tiny-ctc)</td>" in page
    assert "|ε_a|" in page and "\\|" not in page          # escaped pipes rendered as pipes
    assert "<strong>PBC peak above the CTC peak, softening earlier</strong>" in page
    assert "<h2>The paper's numbers and this project's</h2>" in page


def test_report_quotes_the_void_ratio_the_packing_reached(tiny):
    from rve_sampling.packing import prepare_packing, spec_from_section
    from studies.report import load_run
    d, _ = tiny
    md = (d / "docs" / "section4" / "report.md").read_text()
    sc = load_run(d / "run").scene
    reached = prepare_packing(spec_from_section(sc.rve, sc.rve.void_ratio, sc.rve.seed,
                                                sc.effects)).void_ratio   # from the cache
    assert f"RVEs of 60 particles (e0 = {reached:.4f} (target 0.62))" in md


def test_report_without_reference_or_microstructure_runs_no_dem(tiny, tmp_path):
    from studies.report import report
    d, _ = tiny
    r = report([d / "run"], tmp_path / "rep", rve_ref=False, microstructure=False,
               log=lambda m: None)
    md = r["markdown"]
    assert r["references"] == [] and not (tmp_path / "rep" / "rve_reference").exists()
    assert "Pure-RVE reference skipped (--no-rve-reference)." in md
    assert "Force chains and contact normals: skipped (--no-microstructure)." in md
    assert "tiny-ctc_microstructure.png" not in {f.name for f in r["figures"]}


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


def test_band_title_says_no_band_instead_of_nan():
    from studies.report.figures import band_title
    none = band_title({"dip": float("nan"), "angle_to_minor": float("nan"), "diffuse": True})
    assert none.startswith("no band") and "nan" not in none
    assert band_title({"dip": 40.0, "angle_to_minor": 50.0, "diffuse": False}) == \
        "band fit: dip 40°, 50° to the minor stress direction"
    assert band_title({"dip": 40.0, "angle_to_minor": 50.0, "diffuse": True}).startswith(
        "diffuse, no band")


def test_markdown_to_html_renders_tables_lists_and_embeds_figures(tmp_path):
    from studies.report import markdown_to_html, md_table
    png = tmp_path / "figures" / "a.png"
    png.parent.mkdir()
    png.write_bytes(PNG + b"not really an image")
    md = "\n".join(["# Title", "", "Some **bold** and `code`, 3 < 4 <script>x</script>.", "",
                     *md_table(("quantity", "value"), [("|ε_a|", "1 %"), ("q", "2 kPa")]), "",
                     "- first", "  continued", "- second", "",
                     "![a caption with **b**](figures/a.png)", "",
                     "![missing](figures/none.png)", ""])
    page = markdown_to_html(md, tmp_path, title="T & t")
    assert page.startswith("<!DOCTYPE html>") and "<title>T &amp; t</title>" in page
    assert "<h1>Title</h1>" in page
    assert "<strong>bold</strong>" in page and "<code>code</code>" in page
    assert "&lt;script&gt;" in page and "<script>" not in page       # raw HTML is text
    assert "<th>quantity</th>" in page and "<td>|ε_a|</td>" in page and "<td>2 kPa</td>" in page
    assert page.count("<tr>") == 3
    assert "<li>first\ncontinued</li>" in page and "<li>second</li>" in page
    data = base64.b64encode(png.read_bytes()).decode()
    assert f'<figure><img src="data:image/png;base64,{data}" alt="a caption with b" />' \
           "<figcaption>a caption with <strong>b</strong></figcaption></figure>" in page
    assert 'src="figures/none.png"' in page            # a missing file stays a link


def test_colour_bar_ticks_are_distinct_for_a_tiny_range():
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from coupled.figures import colorbar, colour_ticks, pyplot
    plt = pyplot()
    lo, hi = 0.01255, 0.01264                   # a small scene's ε_q: "%.3g" gave 0.0126 ×4
    ticks, labels = colour_ticks(lo, hi)
    assert len(ticks) >= 3 and len(set(labels)) == len(labels)
    assert all(lo <= t <= hi for t in ticks)
    step = np.diff(ticks).min()
    assert all(abs(float(s) - t) <= 0.01 * step for s, t in zip(labels, ticks))
    assert max(len(s) for s in labels) <= 8     # readable: no more digits than needed
    assert colour_ticks(-0.02, 0.02)[1] == ["-0.02", "-0.01", "0", "0.01", "0.02"]
    assert colour_ticks(0.0126, 0.0126)[1] == ["0.0126"]   # a constant field: one tick
    fig, ax = plt.subplots()
    cb = colorbar(fig, ScalarMappable(Normalize(lo, hi), "jet"), ax, "ε_q (-)")
    fig.canvas.draw()
    shown = [t.get_text() for t in cb.ax.get_yticklabels()]
    assert shown == labels and cb.ax.get_ylabel() == "ε_q (-)"
    plt.close(fig)
