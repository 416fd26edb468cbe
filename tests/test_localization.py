"""The localization study (studies/localization, docs/localization.md): the band measured on
synthetic ε_q fields of the 4 x 4 x 8 mesh's own Gauss points (three planes and 3D, the
width, conjugate bands), the theories' formulas and φ, ψ from synthetic element-test curves,
the campaign's scenes, and a tiny real run through ``python -m studies.localization`` to a
record and the report's localization section."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from studies.localization.synthetic import band_field, cube_gauss_points, unit
from studies.localization.synthetic import trace as trace_angle

REPO = Path(__file__).resolve().parents[1]
H = 0.0125   # the element edge of the 4 x 4 x 8 cube


@pytest.fixture(scope="module")
def mesh():
    """Gauss points (reference = deformed) of the 4 x 4 x 8 cube, its bounds, edges."""
    return cube_gauss_points((4, 4, 8))


# ------------------------------------------------------------------------- band measurement
@pytest.mark.parametrize("dip, azimuth", [(60.0, 25.0), (55.0, 20.0)])
@pytest.mark.parametrize("width_el", [1.0, 1.5])
def test_band_angle_on_each_plane_and_in_3d(mesh, dip, azimuth, width_el):
    """A CTC-like plane (dipping 55-60°, its dip direction between x and y): on the x–z and
    y–z surface planes and the diagonal plane the trace's angle within 2° of the known one,
    in 3D the plane's; the resolution (one point more / fewer) is finite and small."""
    from studies.localization.measure import PLANES, band_3d, plane_band, slab
    xyz, lo, hi, h = mesh
    n = unit(dip, azimuth)
    e = band_field(xyz, n, width_el * H, (lo + hi) / 2)
    for name in PLANES:
        sl = slab(name, xyz, xyz, lo, hi, h)
        b = plane_band(sl, e, None, "ctc", H)
        known, _ = trace_angle(n, sl["axis"])
        assert b["angle"] == pytest.approx(known, abs=2.0), (name, b["angle"], known)
        assert np.isfinite(b["angle_step"]) and b["angle_step"] < 2.0
        assert not b["diffuse"] and b["eps_q_in"] > 3 * b["eps_q_out"]
    b3 = band_3d(xyz, e, None, "ctc", H)
    assert b3["angle"] == pytest.approx(dip, abs=2.0)
    assert b3["eps_q_in"] > 3 * b3["eps_q_out"] and np.isfinite(b3["eps_q_in_step"])


@pytest.mark.parametrize("width_el", [1.0, 1.5])
def test_band_width_within_one_element(mesh, width_el):
    from studies.localization.measure import PLANES, band_3d, plane_band, slab
    xyz, lo, hi, h = mesh
    n = unit(60.0, 25.0)
    e = band_field(xyz, n, width_el * H, (lo + hi) / 2, profile="hat")
    b3 = band_3d(xyz, e, None, "ctc", H)
    assert b3["width_el"] == pytest.approx(width_el, abs=1.0)
    assert b3["width_el"] == pytest.approx(b3["width"] / H)
    for name in PLANES:
        sl = slab(name, xyz, xyz, lo, hi, h)
        _, factor = trace_angle(n, sl["axis"])
        b = plane_band(sl, e, None, "ctc", H)
        assert b["width_el"] == pytest.approx(width_el / factor, abs=1.0), name


@pytest.mark.parametrize("width_el", [1.0, 1.5, 2.5])
def test_the_profile_width_reads_the_band_not_the_selection(mesh, width_el):
    """The FWHM across the band: a top hat of width w gives w (3D, within h/8), a Gaussian
    of the same nominal width 2.35 σ = 0.94 w (within h/4); each arm of an X its own width
    (within h/3). The selection's width (top-20 % points) stays near one element whatever
    the band's, which is why it is not the band's width."""
    from studies.localization.measure import band_3d, measure_field
    xyz, lo, hi, h = mesh
    n = unit(55.0, 20.0)
    hat = band_3d(xyz, band_field(xyz, n, width_el * H, (lo + hi) / 2, "hat"), None, "ctc", H)
    assert hat["fwhm_el"] == pytest.approx(width_el, abs=0.125)
    gauss = band_3d(xyz, band_field(xyz, n, width_el * H, (lo + hi) / 2), None, "ctc", H)
    assert gauss["fwhm_el"] == pytest.approx(0.94 * width_el, abs=0.25)
    assert hat["width_el"] < 1.0
    x = np.maximum(band_field(xyz, unit(50, 0), width_el * H, (lo + hi) / 2, "hat"),
                   band_field(xyz, unit(50, 180), width_el * H, (lo + hi) / 2, "hat"))
    m = measure_field(xyz, xyz, x, None, "pbc", lo, hi, h)
    assert m["conjugate"]["conjugate"]
    for arm in m["conjugate"]["planes"]:
        assert arm["fwhm_el"] == pytest.approx(width_el, abs=0.33)
        assert arm["angle"] == pytest.approx(50.0, abs=2.0)
    # the y–z face cuts both arms (planes containing y) along two horizontal traces
    yz = m["planes"]["yz"]["conjugate"]
    assert yz["parallel"] and not yz["conjugate"]
    assert all(t["angle"] < 5.0 for t in yz["parallel_planes"])
    assert not m["planes"]["xz"]["conjugate"]["parallel"]


def test_slabs_take_the_gauss_layer_beside_each_plane(mesh):
    from studies.localization.measure import slab
    xyz, lo, hi, h = mesh
    xz, yz, dg = (slab(p, xyz, xyz, lo, hi, h) for p in ("xz", "yz", "diagonal"))
    assert len(xz["ids"]) == len(yz["ids"]) == 8 * 16        # one Gauss layer of a face
    assert np.all(xyz[xz["ids"], 1] < h[1] / 2) and np.all(xyz[yz["ids"], 0] < h[0] / 2)
    d = np.abs(xyz[dg["ids"], 0] - xyz[dg["ids"], 1]) / math.sqrt(2)
    assert np.all(d <= h[0] / 2 + 1e-12) and len(dg["ids"]) > len(xz["ids"])
    assert dg["s"].max() == pytest.approx(math.hypot(*(hi - lo)[:2]), abs=h[0])


def test_the_angle_is_to_the_minor_stress_direction(mesh):
    """CTE measures to the vertical (σ_a is the minor stress in extension): 90° − dip."""
    from studies.localization.measure import band_3d, plane_band, slab
    xyz, lo, hi, h = mesh
    e = band_field(xyz, unit(60.0, 0.0), H, (lo + hi) / 2)
    sl = slab("xz", xyz, xyz, lo, hi, h)
    ctc, cte = (plane_band(sl, e, None, t, H)["angle"] for t in ("ctc", "cte"))
    assert ctc + cte == pytest.approx(90.0)
    assert band_3d(xyz, e, None, "cte", H)["angle"] == pytest.approx(30.0, abs=2.0)


def test_conjugate_bands_found_in_an_x_not_in_one_band(mesh):
    from studies.localization.measure import conjugate_bands
    xyz, lo, hi, _ = mesh
    c = (lo + hi) / 2
    x = 0.02 + np.maximum(band_field(xyz, unit(55, 0), H, c) - 0.02,
                          band_field(xyz, unit(55, 180), H, c) - 0.02)
    r = conjugate_bands(xyz, x, "pbc")
    assert r["conjugate"], r["why"]
    assert [p["dip"] for p in r["planes"]] == pytest.approx([55, 55], abs=3)
    one = conjugate_bands(xyz, band_field(xyz, unit(55, 0), H, c), "pbc")
    assert not one["conjugate"] and "shares" in one["why"]


def test_the_fits_error_over_many_planes_is_bounded():
    """What the records' resolution does not say: over synthetic planes the 4 x 4 x 8 fit
    reads a band a little steep (the PCA of a band clipped by the side faces), a few degrees
    at most in 3D, and more than the one-point resolution."""
    from studies.localization.synthetic import estimator_error
    err = estimator_error((4, 4, 8), trials=30)
    assert 0 < err["3d"]["mean"] < 2.5 and err["3d"]["max"] < 4.0
    assert all(err[k]["rms"] < 4.0 for k in ("xz", "yz", "diagonal"))
    assert all(err[k]["resolution_median"] < err[k]["rms"] for k in err)


def test_a_uniform_field_is_diffuse(mesh):
    from studies.localization.measure import band_3d
    xyz, *_ = mesh
    e = 0.05 + 0.01 * np.random.default_rng(0).uniform(size=len(xyz))
    assert band_3d(xyz, e, None, "cte", H)["diffuse"]


def synthetic_measurement(mesh, test, e, weak=False):
    """A measure_run-like record of a synthetic field (no run): what the section reads."""
    from studies.localization.measure import measure_field
    xyz, lo, hi, h = mesh
    pts = {"eps_v": -0.05, "eps_q": 0.3, "q_peak": 2.5e5, "q_final": 1.2e5, "gp": 0,
           "xyz": [0, 0, 0]}
    return {"run": f"synthetic-{test}", "test": test, "weak": weak, "elements": [4, 4, 8],
            "size": [0.05, 0.05, 0.1], "step": 33, "axial_strain": 0.06, "completed": True,
            "curve": {"peak": 3e5, "peak_strain": 0.015, "min": 1e5, "min_strain": -0.003,
                      "residual": 2e5},
            "eps_q": {"max": float(e.max())},
            **measure_field(xyz, xyz, e, e / 10, test, lo, hi, h),
            "points": {"inside": pts, "outside": pts, "away_from_platens": True}}


def test_the_section_checks_the_papers_findings(mesh):
    """Synthetic runs as the paper found them (CTC steeper than PBC, PBC an X, CTE uniform):
    each finding holds; without the runs, each is "not run"."""
    from studies.localization.report import findings, section_lines
    from studies.localization.theory import orientations
    xyz, lo, hi, _ = mesh
    c = (lo + hi) / 2
    ctc = band_field(xyz, unit(62, 0), H, c)     # dipping towards x: steepest on x–z
    pbc = 0.02 + np.maximum(band_field(xyz, unit(55, 0), H, c),
                            band_field(xyz, unit(55, 180), H, c)) - 0.02
    cte = 0.05 + 0.01 * np.random.default_rng(0).uniform(size=len(xyz))
    items = [(f"synthetic-{t}", synthetic_measurement(mesh, t, e),
              {"path": t, "particles": 300, "strain": 0.06, "phi": 34.0, "psi": 12.0,
               "phi_strain": 0.015, "psi_strain": 0.01, "stress_ratio_peak": 0.56,
               "element_test": "synthetic", **orientations(34.0, 12.0)})
             for t, e in (("ctc", ctc), ("pbc", pbc), ("cte", cte))]
    lines = findings(items)
    assert all(": holds:" in line for line in lines), lines
    assert "PBC 5" in lines[0] and "(conjugate pair's mean)" in lines[0]
    md = "\n".join(section_lines(items))
    assert "| synthetic-ctc | x–z surface (y = 0) |" in md
    assert "Mohr–Coulomb 45° + φ/2" in md and "| 62.0° | 51.0° | 56.5° |" in md
    assert "(conjugate pair; one plane:" in md and "| conjugate bands |" in md
    assert "| q at point A: peak, final | peak q 255 kPa, residual 118 kPa" in md
    assert all(": not run" in line for line in findings([]))
    # a band dipping towards a corner reads steeper on the diagonal than on either face
    corner = synthetic_measurement(mesh, "ctc", band_field(xyz, unit(62, 45), H, c))
    assert ": does not hold:" in findings([("corner", corner, None)])[1]
    # CTE with a band is not diffuse; PBC with one band has no conjugate pair
    one = synthetic_measurement(mesh, "pbc", band_field(xyz, unit(55, 0), H, c))
    banded = synthetic_measurement(mesh, "cte", band_field(xyz, unit(30, 0), H, c))
    lines = findings([("one", one, None), ("banded", banded, None)])
    assert ": does not hold:" in lines[2] and ": does not hold:" in lines[3]


# ---------------------------------------------------------------------------------- theory
def test_theory_angles_on_known_phi_and_psi():
    from studies.localization.theory import arthur, mohr_coulomb, orientations, roscoe
    assert mohr_coulomb(30.0) == 60.0 and roscoe(10.0) == 50.0 and arthur(30.0, 10.0) == 55.0
    assert orientations(36.0, 12.0) == {"mohr_coulomb": 63.0, "roscoe": 51.0, "arthur": 57.0}


def test_dilatancy_formulas_on_the_mohr_coulomb_flow_rule():
    """Strain rates of the MC flow rule with a known ψ (compression positive) give it back:
    triaxial compression ε1 = 2λ(1 − s), ε_v = −4λs; extension ε3 = −2λ(1 + s), ε_v = −4λs;
    plane strain ε1 = λ(1 − s), ε3 = −λ(1 + s)."""
    from studies.localization.theory import sin_psi, sin_psi_plane_strain
    for psi in (0.0, 8.0, 20.0):
        s = math.sin(math.radians(psi))
        assert sin_psi("ctc", -4 * s / (2 * (1 - s))) == pytest.approx(s, abs=1e-12)
        assert sin_psi("cte", -4 * s / (-2 * (1 + s))) == pytest.approx(s, abs=1e-12)
        d1, d3 = 1 - s, -(1 + s)
        assert sin_psi_plane_strain(d1, d3) == pytest.approx(s, abs=1e-12)
        assert sin_psi("pbc", (d1 + d3) / d1) == pytest.approx(s, abs=1e-12)
    assert sin_psi("ctc", -0.5) > 0        # dilation (dε_v < 0 in compression) is ψ > 0


def synthetic_test(path, phi=32.0, psi=14.0):
    """An element test's curves: the stress ratio peaking at sin φ at 2 %, the MC flow rule's
    dilatancy peaking at sin ψ at 1.5 % (contraction at the start)."""
    ea = np.linspace(0, 0.05, 501)
    ratio = np.maximum(math.sin(math.radians(phi)) * np.exp(-((ea - 0.02) / 0.015) ** 2), 0.05)
    s3 = np.full_like(ea, 1e5)
    s1 = s3 * (1 + ratio) / (1 - ratio)
    s = math.sin(math.radians(psi)) * np.exp(-((ea - 0.015) / 0.01) ** 2) \
        - 0.1 * np.exp(-ea / 0.003)

    def integral(rate, x):
        return np.concatenate([[0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(x))])
    if path == "ctc":
        return ea, np.stack([s3, s3, s1], 1), integral(-2 * s / (1 - s), ea), None
    if path == "cte":
        e3 = -ea
        return e3, np.stack([s1, s1, s3], 1), integral(2 * s / (1 + s), e3), None
    e3 = integral(-(1 + s) / (1 - s), ea)       # plane strain: the lateral strain ε_xx
    return ea, np.stack([s3, 0.5 * (s1 + s3), s1], 1), ea + e3, e3


@pytest.mark.parametrize("path", ["ctc", "cte", "pbc"])
def test_phi_and_psi_from_a_synthetic_element_test(path):
    from studies.localization.theory import angles_from_curves
    ea, principal, ev, exx = synthetic_test(path)
    out = angles_from_curves(path, ea, principal, ev, strain_xx=exx)
    assert out["phi"] == pytest.approx(32.0, abs=0.5)
    assert out["psi"] == pytest.approx(14.0, abs=0.5)
    sign = -1 if path == "cte" else 1
    assert out["phi_strain"] == pytest.approx(sign * 0.02, abs=0.001)
    assert out["psi_strain"] == pytest.approx(sign * 0.015, abs=0.001)
    assert out["mohr_coulomb"] == pytest.approx(45 + out["phi"] / 2)
    if path == "pbc":   # the plane-strain form and the ε_v form agree when ε_yy = 0
        alt = angles_from_curves(path, ea, principal, ev)
        assert alt["psi"] == pytest.approx(out["psi"], abs=0.05)


# ---------------------------------------------------------------------------------- scenes
SCENES = sorted((REPO / "studies" / "scenes" / "localization").glob("*.toml"))


def test_the_campaign_scenes_are_there():
    assert {p.stem for p in SCENES} == {"ctc", "pbc", "cte", "weak_ctc", "ctc_2x2x4",
                                         "pbc_2x2x4", "pbc_3x3x6"}


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_scene_loads_and_is_the_campaigns(path):
    from coupled.scene import load_scene
    sc = load_scene(path)
    mesh = {"2x2x4": [2, 2, 4], "3x3x6": [3, 3, 6]}.get(path.stem.rsplit("_", 1)[-1],
                                                         [4, 4, 8])
    assert list(sc.specimen.elements) == mesh
    assert sc.specimen.shape == "cube" and list(sc.specimen.size) == [0.05, 0.05, 0.1]
    assert sc.scene.name == "localization-" + path.stem.replace("_", "-")
    assert (sc.rve.particles, sc.rve.void_ratio, sc.rve.pressure, sc.rve.update) == \
        (300, 0.528, 1e5, "restore")
    assert sc.loading.test == {"ctc": "ctc", "pbc": "pbc", "cte": "cte", "weak_ctc": "ctc",
                               "ctc_2x2x4": "ctc", "pbc_2x2x4": "pbc",
                               "pbc_3x3x6": "pbc"}[path.stem]
    assert sc.loading.platens == "rough" and sc.loading.axial_strain == 0.06
    assert sc.loading.first_step > 0 and sc.load_steps == 33
    assert max(sc.load_schedule) <= 0.06 / sc.loading.steps + 1e-12
    assert (sc.solver.rtol_force, sc.solver.substeps, sc.solver.iterate_bound) == (0.01, 4, 4.0)
    assert set(sc.outputs.fields) >= {"eps_q", "eps_v", "void_ratio", "mean_rotation",
                                      "displacement", "stress"}
    assert sc.outputs.checkpoint_every == 2 and sc.outputs.every <= 5
    assert bool(sc.weak_zone.rows) == ("weak" in path.stem)
    # the settings the brief names sit at the top of the file, above [scene]
    text = path.read_text()
    assert text.index("[solver]") < text.index("[scene]")
    # [solver] only at its defaults otherwise
    from coupled.scene import default
    for key in ("max_iterations", "max_cuts", "anderson", "predictor", "keep_cut"):
        assert getattr(sc.solver, key) == default("solver", key)


def test_weak_row_is_at_mid_height():
    from coupled.scene import load_scene
    sc = load_scene(REPO / "studies" / "scenes" / "localization" / "weak_ctc.toml")
    assert list(sc.weak_zone.rows) == [4] and list(sc.weak_zone.x_columns) == [0]
    assert sc.weak_zone.void_ratio == 0.707


def test_projection_scales_the_resources_estimate_to_the_measured_speed():
    from coupled.resources import dem_steps_per_second, estimate_resources
    from coupled.scene import load_scene
    from studies.localization.projection import project
    sc = load_scene(REPO / "studies" / "scenes" / "localization" / "ctc.toml")
    tabled = dem_steps_per_second(300)
    p = project(sc, tabled / 2)
    est = estimate_resources(sc)
    assert p.resources_seconds == pytest.approx(2 * est.seconds_total)
    assert p.rves == 1024 and p.load_steps == 33
    assert 0 < p.held_seconds < p.resources_seconds
    assert any("per load step" in line for line in p.lines())


# ------------------------------------------------------------------------------- a real run
TINY = """
[scene]
name = "localization-tiny"

[specimen]
size = [0.05, 0.05, 0.1]
elements = [1, 1, 2]

[rve]
particles = 60
void_ratio = 0.62
seed = 4

[loading]
test = "ctc"
axial_strain = 0.004
steps = 2

[solver]
# the setting the machinery tests are written at (tests/scenes.py TEST_SOLVER)
rtol_force = 0.03
substeps = 1
iterate_bound = 0.0

[parallel]
backend = "serial"

[outputs]
fields = ["displacement", "eps_q", "eps_v", "stress", "void_ratio", "mean_rotation"]
every = 1
checkpoint_every = 2
vtk = false
log = false
"""


@pytest.mark.requires_yade
@pytest.mark.slow
def test_tiny_run_to_a_record_and_a_report_section(tmp_path, packing_cache):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY)
    records = tmp_path / "records"
    cmd = [sys.executable, "-m", "studies.localization", "--scene", str(scene), "--out",
           str(tmp_path / "run"), "--archive", "--records", str(records)]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "projection: measured DEM speed" in r.stdout and "per load step" in r.stdout
    assert "ETA" in r.stdout and "theories (φ =" in r.stdout
    assert "| `tiny` | `python -m studies.localization --scene" in r.stdout
    rec = records / "tiny"
    names = {p.relative_to(rec).as_posix() for p in rec.rglob("*") if p.is_file()}
    assert {"scene.toml", "summary.json", "run.json", "results.nc", "localization.json",
            "figures/localization_xz.png", "figures/localization_yz.png",
            "figures/localization_diagonal.png", "figures/stress_strain.png",
            "figures/localization_history.png",
            "rve_reference/ctc/rve_test.nc"} <= names
    assert not any(n.startswith("checkpoint") or n.endswith((".vtu", ".h5")) for n in names)
    m = json.loads((rec / "localization.json").read_text())
    assert set(m["planes"]) == {"xz", "yz", "diagonal"} and m["theory"]["phi"] > 10
    assert [r["step"] for r in m["history"]] == [1, 2]   # every output step but the initial
    # the same command again: the finished run is kept, nothing runs again
    again = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=900)
    assert again.returncode == 0 and "finished, kept" in again.stdout
    # the report on the record: the localization section, the theories from the record's
    # element test (no new reference), the paper's table
    from studies.cli import main
    assert main(["report", str(rec), "--out", str(tmp_path / "rep"), "--no-rve-reference",
                 "--no-microstructure"]) == 0
    md = (tmp_path / "rep" / "report.md").read_text()
    assert "## Strain localization" in md
    assert md.index("## Strain localization") < md.index("## Runs")
    assert "| localization-tiny | x–z surface (y = 0) |" in md
    assert f"φ = {m['theory']['phi']:.1f}°" in md
    assert "| peak σ_a | 311 kPa" in md
    assert "**CTE: diffuse failure, no band** (§4.2, Fig. 8(b)): not run" in md
    assert "localization-tiny_localization_xz.png" in md
    # with the reference curves: the record's own element test is copied, none is run
    logged = []
    from studies.report.build import report
    report([rec], tmp_path / "rep2", microstructure=False, log=logged.append)
    assert any("the one stored in" in m for m in logged), logged
    assert not any("to |eps_a|" in m for m in logged), logged
    assert (tmp_path / "rep2" / "rve_reference" / "ctc" / "rve_test.nc").read_bytes() == \
        (rec / "rve_reference" / "ctc" / "rve_test.nc").read_bytes()


RECORDS = Path(__file__).parents[1] / "studies" / "localization" / "records"


@pytest.mark.parametrize("name", sorted(p.name for p in RECORDS.glob("*")
                                        if (p / "localization.md").exists()))
def test_a_committed_record_gives_its_measurement_again(name, tmp_path):
    """A record measured again from its own files (results.nc, the cached element test)
    gives the same localization.md but for the folder it names, and makes no element test
    anew (the cached one is used as it is)."""
    import shutil
    from studies.localization.study import analyse
    shutil.copytree(RECORDS / name, tmp_path / name)
    cached = {p: p.read_bytes() for p in (tmp_path / name / "rve_reference").rglob("*")
              if p.is_file()}
    analyse(tmp_path / name, log=lambda m: None)
    assert cached and cached == {p: p.read_bytes()
                                 for p in (tmp_path / name / "rve_reference").rglob("*")
                                 if p.is_file()}
    kept = (RECORDS / name / "localization.md").read_text()
    ran_in = kept.splitlines()[2].strip("`")            # the folder the run was measured in
    made = (tmp_path / name / "localization.md").read_text().replace(str(tmp_path / name), ran_in)
    assert made == kept
