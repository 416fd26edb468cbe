"""results.nc of a coupled run is a schema kind (coupled_run_results) the validator checks;
vtk/steps.pvd is the ParaView time series of the written .vtu files; validate says clearly
what it cannot take. A linear-elastic run (no DEM): seconds."""
from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import h5py
import numpy as np
import pytest
import xarray as xr

import data_schema as S
from coupled.outputs import write_pvd

ROOT = Path(__file__).resolve().parents[1]
EXE = str(Path(sys.executable).with_name("femxdem"))
STEPS, EVERY = 5, 2


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """The default scene, linear elastic, 5 uniform steps to 1 %, fields every 2 steps."""
    out = tmp_path_factory.mktemp("le") / "run"
    r = subprocess.run(
        [EXE, "run", str(ROOT / "studies/scenes/default.toml"),
         "--set", "material.kind=linear_elastic", "--set", f"loading.steps={STEPS}",
         "--set", "solver.substeps=1",   # a row per load step
         "--set", "loading.axial_strain=0.01", "--set", "loading.first_step=0",
         "--set", f"outputs.every={EVERY}",
         "--set", 'outputs.fields=["displacement","eps_q","eps_v","stress","p","q"]',
         "--set", "outputs.figures=false", "--out", str(out)],
        capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return out


def copy_results(run_dir, tmp_path, edit) -> Path:
    """results.nc copied, then ``edit(h5py.File)`` applied to the copy."""
    path = tmp_path / "results.nc"
    path.write_bytes((run_dir / "results.nc").read_bytes())
    with h5py.File(path, "a") as f:
        edit(f)
    return path


def test_results_of_a_run_validate(run_dir, capsys):
    path = run_dir / "results.nc"
    report = S.validation_report(path)
    assert report.valid, report.summary()
    assert report.kind == "coupled_run_results" and report.n_rows == STEPS + 1
    assert S.main_validate([str(path)]) == 0
    assert capsys.readouterr().out.strip() == \
        f"{path}: valid ({STEPS + 1} rows, schema {S.SCHEMA_VERSION}, kind coupled_run_results)"


def test_results_carry_units_long_names_and_coordinates(run_dir):
    kind = S.get_kind("coupled_run_results")
    with xr.open_dataset(run_dir / "results.nc", engine="h5netcdf") as ds:
        assert ds.attrs["kind"] == "coupled_run_results"
        assert ds.attrs["schema_version"] == S.SCHEMA_VERSION and "scene" in ds.attrs
        assert {"step", "axial_strain"} <= set(ds.coords)
        for name, xv in ds.variables.items():
            var = kind.variables[name]
            assert xv.attrs["units"] == var.units, name
            assert xv.attrs["long_name"], name
            assert xv.dims == kind.file_dims(var), name
        # the readers' names still work
        assert ds.axial_strain.values[-1] == pytest.approx(0.01)
        assert ds.axial_stress.dims == ("step_index",) and ds.step.values.tolist() == \
            list(range(STEPS + 1))
        assert ds.output_step_number.values.tolist() == [0, 2, 4, 5]
    res = S.read_results(run_dir / "results.nc")
    assert {"step", "axial_strain", "gp_stress", "field_eps_q"} <= set(res)


def test_a_variable_without_units_is_named(run_dir, tmp_path):
    path = copy_results(run_dir, tmp_path, lambda f: f["gp_q"].attrs.__delitem__("units"))
    problems = S.validate(path)
    assert any(p.startswith("gp_q: expected units 'Pa', found None") for p in problems), \
        problems
    with pytest.raises(S.SchemaError, match="gp_q"):
        S.validate_or_raise(path)


@pytest.mark.parametrize("edit,name,text", [
    (lambda f: f["field_p"].__setitem__((1, 3), f["field_p"][1, 3] + 1e3), "field_p",
     "expected -tr(field_stress)/3"),
    (lambda f: f["axial_stress"].__setitem__(2, np.nan), "axial_stress", "expected finite"),
    (lambda f: f["node_xyz"].attrs.__delitem__("long_name"), "node_xyz", "long_name"),
    (lambda f: f.__delitem__("gp_stress"), "gp_stress", "required variable missing"),
])
def test_results_defects_are_named(run_dir, tmp_path, edit, name, text):
    problems = S.validate(copy_results(run_dir, tmp_path, edit))
    assert any(p.startswith(f"{name}:") and text in p for p in problems), problems


def test_results_dataset_checks_what_it_builds():
    n, t = 3, 2
    data = {"step": np.arange(n), "substep": np.zeros(n, np.int64),
            "axial_strain": np.linspace(0, 0.01, n), "axial_stress": np.full(n, 1e5),
            "axial_stress_current": np.full(n, 1e5), "volumetric_strain": np.zeros(n),
            "confining": np.full(n, 1e5), "newton_iterations": np.ones(n, np.int64),
            "top_force": np.zeros(n), "tracked_gauss_point": np.arange(t),
            "gp_stress": np.broadcast_to(-1e5 * np.eye(3), (n, t, 3, 3)),
            "gp_p": np.full((n, t), 1e5), "gp_q": np.zeros((n, t)),
            "gp_eps_v": np.zeros((n, t)), "gp_eps_q": np.zeros((n, t)),
            "output_step_number": np.array([0, 2]), "node_xyz": np.zeros((2, 4, 3)),
            "node_displacement": np.zeros((2, 4, 3))}
    ds = S.results_dataset(data, {"scene": "x"})
    assert S.check_dataset(ds) == [] and set(ds.coords) == {"step", "axial_strain"}
    assert np.array_equal(ds.gp_stress.values, data["gp_stress"])
    with pytest.raises(S.SchemaError, match="gp_p: expected -tr"):
        S.results_dataset(dict(data, gp_p=-data["gp_p"]))       # tension-positive p
    with pytest.raises(S.SchemaError, match="gp_q"):
        S.results_dataset(dict(data, gp_q=np.zeros(n)))         # lost the tracked dim
    with pytest.raises(KeyError, match="allowed"):
        S.results_dataset(dict(data, gp_contacts=np.zeros((n, t))))


def pvd_entries(path: Path) -> list[tuple[float, str]]:
    root = ET.parse(path).getroot()
    assert root.tag == "VTKFile" and root.get("type") == "Collection"
    return [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]


def test_pvd_lists_every_written_vtu(run_dir):
    vtk = run_dir / "vtk"
    entries = pvd_entries(vtk / "steps.pvd")
    written = sorted(p.name for p in vtk.glob("*.vtu"))
    assert sorted(f for _, f in entries) == written
    with xr.open_dataset(run_dir / "results.nc", engine="h5netcdf") as ds:
        assert [t for t, _ in entries] == ds.output_step_number.values.tolist()  # time = step
    assert not list(vtk.glob("*.tmp"))


def test_write_pvd_replaces_the_collection_whole(tmp_path):
    path = tmp_path / "steps.pvd"
    write_pvd(path, [(0, "step_00000.vtu")])
    write_pvd(path, [(0, "step_00000.vtu"), (5, "step_00005.vtu")])
    assert pvd_entries(path) == [(0.0, "step_00000.vtu"), (5.0, "step_00005.vtu")]
    assert [p.name for p in tmp_path.iterdir()] == ["steps.pvd"]


def test_validate_a_directory_or_another_file_says_what_it_takes(run_dir, capsys):
    for path in (run_dir, run_dir / "scene.toml", run_dir / "vtk" / "steps.pvd"):
        with pytest.raises(S.NotValidatable) as err:
            S.validate(path)
        msg = str(err.value)
        assert msg.startswith(f"{path}: ") and "\n" not in msg
        assert "femxdem validate takes" in msg and "results.nc" in msg
        assert isinstance(err.value, ValueError)  # the CLI reports ValueErrors as bad input
    good = run_dir / "results.nc"
    assert S.main_validate([str(run_dir), str(good)]) == 2
    out, err = capsys.readouterr()
    assert out.strip() == f"{good}: valid ({STEPS + 1} rows, schema {S.SCHEMA_VERSION}, " \
                          "kind coupled_run_results)"
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"femxdem validate: error: {run_dir}: is a "
                                                   "directory"), err
