"""Only the effects a scene names are simulated or computed (issue 7, first part)."""
from __future__ import annotations

import numpy as np
import xarray as xr
from dem_probe import contact_functors, engine_names

from coupled.dem.rve import RVE
from coupled.run import run_scene
from coupled.scene import scene_from_text
from scenes import QUIET, scene_toml

LE = """
[specimen]
elements = [2, 2, 4]
[material]
kind = "linear_elastic"
E = 5e7
nu = 0.3
[loading]
axial_strain = 0.001
steps = 1
[effects]
gravity = {gravity}
gravity_density = 2000.0
[outputs]
fields = ["stress"]
vtk = false
figures = false
"""


def _szz_by_height(tmp_path, gravity):
    out = tmp_path / f"g{gravity}"
    run_scene(scene_from_text(LE.format(gravity=str(gravity).lower())), out, log=lambda m: None)
    with xr.open_dataset(out / "results.nc", engine="h5netcdf") as ds:
        s = ds.field_stress.values[-1]
        z = ds.node_xyz.values[-1]
    from coupled.run import build_specimen
    sc = scene_from_text(LE.format(gravity="false"))
    spec = build_specimen(sc)
    zc = z[spec.conn].mean(axis=1)          # element centroids
    szz = s[:, 2, 2].reshape(-1, 8).mean(axis=1)
    return zc[:, 2], szz


def test_gravity_only_when_asked_and_it_adds_the_weight_gradient(tmp_path):
    z0, s0 = _szz_by_height(tmp_path, False)
    z1, s1 = _szz_by_height(tmp_path, True)
    slope0 = np.polyfit(z0, s0, 1)[0]
    slope1 = np.polyfit(z1, s1, 1)[0]
    # without gravity no vertical gradient beyond the platens' end effects; with it,
    # dσ_zz/dz = ρ g (tension positive: compression grows downwards)
    assert abs(slope1 - slope0 - 2000.0 * 9.81) < 0.1 * 2000.0 * 9.81, (slope0, slope1)


def test_rve_runs_only_the_engines_of_its_physics(dense100):
    rve = RVE(dense100.path)
    assert engine_names(rve) == ["ForceResetter", "InsertionSortCollider", "InteractionLoop",
                                 "NewtonIntegrator"]
    rve.solve(np.diag([0, 0, -1e-3]))
    assert engine_names(rve)[-1] == "NewtonIntegrator" and len(engine_names(rve)) == 4
    assert contact_functors(rve) == ["Ig2_Sphere_Sphere_ScGeom", "Ip2_FrictMat_FrictMat_FrictPhys",
                                     "Law2_ScGeom_FrictPhys_CundallStrack"]
    assert rve.diagnostics(()) == {}                       # nothing unless asked
    assert set(rve.diagnostics(("void_ratio",))) == {"void_ratio"}
    rve.close()


def test_rolling_resistance_only_when_named_and_it_raises_the_peak(packing_cache):
    """effects.rolling_resistance = η_r: the packing is consolidated with the moment law and
    the RVE runs its functors (and no other engine); a drained CTC peaks higher."""
    from coupled.dem.element_tests import ElementTest, run_element_test
    from rve_sampling.packing import prepare_packing, spec_from_section
    sc = scene_from_text("[rve]\nparticles = 100\nvoid_ratio = 0.56\nseed = 3\n"
                         "[effects]\nrolling_resistance = 0.1\n")
    plain = spec_from_section(sc.rve, 0.56, 3)
    rolling = spec_from_section(sc.rve, 0.56, 3, sc.effects)
    assert rolling.contact.rolling_friction == 0.1 and plain.contact.rolling_friction == 0.0
    assert rolling.key() != plain.key()
    peaks = {}
    for name, spec in (("plain", plain), ("rolling", rolling)):
        rve = RVE(prepare_packing(spec, packing_cache, log=lambda m: None).path)
        assert len(engine_names(rve)) == 4
        if name == "rolling":
            assert contact_functors(rve) == ["Ig2_Sphere_Sphere_ScGeom6D",
                                             "Ip2_CohFrictMat_CohFrictMat_CohFrictPhys",
                                             "Law2_ScGeom6D_CohFrictPhys_CohesionMoment"]
        peaks[name] = run_element_test(rve, ElementTest(path="ctc", axial_strain=0.02))["q"].max()
        rve.close()
    print(peaks)
    assert peaks["rolling"] > 1.15 * peaks["plain"]


def test_rolling_stiffness_alone_is_refused():
    import pytest
    from coupled.scene import SceneError
    with pytest.raises(SceneError, match=r"\[effects\]\.rolling_stiffness"):
        scene_from_text("[effects]\nrolling_stiffness = 2.0\n")


def test_random_field_draws_packings_per_gauss_point_only_when_named(packing_cache, tmp_path):
    """effects.random_field: the Gauss points start from rve.realizations packings (seeds
    rve.seed + k) drawn with the scene's seed; without it every point shares one packing, and
    a homogeneous element then answers the same at every point."""
    from coupled.run import build_specimen, plan_packings
    from rve_sampling.packing import packing_provider

    def text(seed, rf):
        return scene_toml(
            "random-field", scene={"seed": seed},
            specimen={"size": [0.05, 0.05, 0.05], "elements": [1, 1, 1]},
            rve={"particles": 100, "void_ratio": 0.56, "seed": 1, "realizations": 2},
            loading={"platens": "smooth", "axial_strain": 0.004, "steps": 2},
            effects={"random_field": rf}, parallel={"backend": "serial"},
            outputs={"fields": ["stress"], "track": list(range(8)), **QUIET})
    uniform = scene_from_text(text(1, False))
    field = scene_from_text(text(1, True))
    req_u, idx_u = plan_packings(uniform, build_specimen(uniform))
    req_f, idx_f = plan_packings(field, build_specimen(field))
    assert [r.seed for r in req_u] == [1] and set(idx_u) == {0}
    assert [r.seed for r in req_f] == [1, 2] and set(idx_f) == {0, 1}
    again = plan_packings(field, build_specimen(field))[1]
    other = scene_from_text(text(5, True))
    assert np.array_equal(again, idx_f)
    assert not np.array_equal(plan_packings(other, build_specimen(other))[1], idx_f)
    spread = {}
    for name, sc in (("uniform", uniform), ("field", field)):
        run_scene(sc, tmp_path / name, packing_provider(log=lambda m: None), log=lambda m: None)
        with xr.open_dataset(tmp_path / name / "results.nc", engine="h5netcdf") as ds:
            spread[name] = float(ds.gp_q.values[-1].std() / ds.gp_q.values[-1].mean())
            # no output the scene did not name: only the stress field, no diagnostics
            assert [k for k in ds.data_vars if k.startswith("field_")] == ["field_stress"]
            assert not any(k in ds for k in ("gp_void_ratio", "gp_fabric_anisotropy",
                                             "gp_mean_rotation", "gp_coordination_number"))
        assert sorted(p.name for p in (tmp_path / name).iterdir()) == [
            "results.nc", "run.json", "run.lock", "scene.toml", "summary.json"]  # no log, VTK, figures
    print(spread)
    assert spread["field"] > 3 * spread["uniform"]
