"""data_schema: registry, record files (write/read/reopen), validator, xarray, histories."""
from __future__ import annotations

import os
import warnings

import h5py
import numpy as np
import pytest
import xarray as xr

import data_schema as S
from data_schema import _journal


def symmetric_tangent(rng, n):
    """Random (n,3,3,3,3) tangents with major and both minor symmetries."""
    d = rng.normal(size=(n, 3, 3, 3, 3)) * 1e7
    d = d + d.transpose(0, 2, 1, 3, 4)
    d = d + d.transpose(0, 1, 2, 4, 3)
    return d + d.transpose(0, 3, 4, 1, 2)


def solve_rows(n, step=0, seed=0, diagnostics=()):
    """n schema-conforming rve_solve rows (dict of arrays)."""
    rng = np.random.default_rng(seed + 1000 * step)
    rows = dict(
        run_id="run-1", path_id=-1, step=step, iteration=np.arange(n) % 3,
        gauss_point=np.arange(n), gauss_xyz=rng.normal(size=(n, 3)), rve_id="a1b2",
        grad_du=rng.normal(size=(n, 3, 3)) * 1e-4,
        stress_before=np.broadcast_to(-1e5 * np.eye(3), (n, 3, 3)),
        stress=-1e5 * np.eye(3) + rng.normal(size=(n, 3, 3)) * 1e3,
        tangent=symmetric_tangent(rng, n), dem_steps=rng.integers(50, 200, n),
        seconds=rng.random(n), worker=np.arange(n) % 2, committed=False,
        used_predictor=np.arange(n) % 2 == 0)
    extra = dict(void_ratio=0.53 + 0.01 * rng.random(n), fabric=np.eye(3) / 3,
                 fabric_anisotropy=rng.random(n), mean_rotation=rng.normal(size=(n, 3)) * 1e-2,
                 coordination_number=4.5, unbalanced_force=1e-3, void_ratio_before=0.53,
                 fabric_before=np.eye(3) / 3)
    rows.update({k: extra[k] for k in diagnostics})
    return rows


def write_file(path, n=10, diagnostics=(), **kw):
    with S.RecordWriter(path, "rve_solve", diagnostics=diagnostics, mode="w", **kw) as w:
        w.append(solve_rows(n, diagnostics=diagnostics))
        w.commit()
    return path


# ----------------------------------------------------------------------------- registry
def test_registry_lookup_and_errors():
    v = S.variable("tangent", "rve_solve")
    assert v.shape == (3, 3, 3, 3) and v.units == "Pa" and v.dtype == "float64"
    assert v.required and v.finite and v.dims == ("i", "j", "k", "l")
    assert S.variable("fabric", "rve_history").equation == "eq. 14"
    assert S.SCHEMA_VERSION == "1.2" and S.parse_version(S.SCHEMA_VERSION) == (1, 2)
    assert set(S.kinds()) >= {"rve_solve", "rve_history", "coupled_run_results"}
    assert "void_ratio_before" in S.optional_names("rve_solve")
    assert "void_ratio_before" not in S.optional_names("rve_history")
    with pytest.raises(KeyError, match="unknown variable 'strss'.*allowed: run_id"):
        S.variable("strss", "rve_solve")
    with pytest.raises(KeyError, match="unknown kind 'nope'.*rve_solve"):
        S.variable("stress", "nope")
    with pytest.raises(Exception):
        v.units = "kPa"  # frozen
    assert S.version_compatible("1.7") and not S.version_compatible("2.0")


# ----------------------------------------------------------------------------- round trip
def test_round_trip_dict_and_list_of_dicts(tmp_path):
    path = tmp_path / "rve_log.h5"
    diags = ("void_ratio", "fabric", "mean_rotation")
    rows = solve_rows(7, diagnostics=diags)
    with S.RecordWriter(path, "rve_solve", diagnostics=diags,
                        attrs={"run_id": "run-1", "scene": "[mesh]\nnx = 2\n"}) as w:
        assert w.append(rows) == 7
        one = {k: (v[0] if np.ndim(v) == len(S.variable(k, "rve_solve").shape) + 1 else v)
               for k, v in solve_rows(1, step=1, diagnostics=diags).items()}
        listed = [dict(one, gauss_point=i) for i in range(3)]
        assert w.append(listed) == 3
        assert w.n_rows_pending == 10 and w.n_rows_committed == 0
        assert w.commit() == 10
    got = S.read_records(path)
    assert set(got) == {v.name for v in S.variables("rve_solve", required=True)} | set(diags)
    np.testing.assert_array_equal(got["tangent"][:7], rows["tangent"])
    np.testing.assert_array_equal(got["stress"][:7], rows["stress"])
    np.testing.assert_array_equal(got["gauss_point"][7:], [0, 1, 2])
    assert got["run_id"].tolist() == ["run-1"] * 10
    assert got["step"].dtype == np.int64 and got["committed"].dtype == bool
    assert got["used_predictor"][:7].tolist() == rows["used_predictor"].tolist()
    attrs = S.read_attrs(path)
    assert attrs["schema_version"] == S.SCHEMA_VERSION and attrs["kind"] == "rve_solve"
    assert attrs["scene"].startswith("[mesh]") and attrs[S.N_ROWS_ATTR] == 10
    assert "created" in attrs
    with h5py.File(path, "r") as f:  # the stored layout
        assert f["tangent"].shape == (10, 3, 3, 3, 3)
        assert f["tangent"].maxshape == (None, 3, 3, 3, 3)
        assert f["tangent"].compression == "gzip" and f["tangent"].chunks[0] == 1024
        assert f["stress"].attrs["units"] == "Pa"
        assert h5py.check_string_dtype(f["rve_id"].dtype).encoding == "utf-8"
        assert "fabric_anisotropy" not in f
    assert S.validate(path) == []


def test_read_selection_where_and_rows(tmp_path):
    path = tmp_path / "log.h5"
    with S.RecordWriter(path) as w:
        for step in range(3):
            w.append(solve_rows(6, step=step))
            w.set_pending("committed", True, where={"iteration": 2})
            w.commit()
    got = S.read_records(path, ["stress", "step"], where={"committed": True})
    assert set(got) == {"stress", "step"} and len(got["step"]) == 6
    got = S.read_records(path, ["step"], where={"step": [0, 2], "worker": 1})
    assert got["step"].tolist() == [0, 0, 0, 2, 2, 2]
    mask = S.read_records(path, ["worker"])["worker"] == 1
    got = S.read_records(path, ["step"], where=mask)
    assert got["step"].tolist() == [0] * 3 + [1] * 3 + [2] * 3
    with pytest.raises(ValueError, match="bool mask"):
        S.read_records(path, ["step"], where=lambda cols: cols)  # callables are not selections
    with pytest.raises(TypeError, match="callable"):
        S.read_records(path, ["step"], where={"worker": lambda w: w == 1})
    assert S.read_records(path, ["step"], rows=slice(6, 12))["step"].tolist() == [1] * 6
    with pytest.raises(KeyError, match="allowed"):
        S.read_records(path, ["strss"])
    with pytest.raises(KeyError, match="not stored"):
        S.read_records(path, ["fabric"])


def test_writer_rejects_bad_rows(tmp_path):
    w = S.RecordWriter(tmp_path / "log.h5", diagnostics=("void_ratio",))
    good = solve_rows(4, diagnostics=("void_ratio",))
    cases = {
        "stress": dict(good, stress=np.full((4, 3, 3), np.nan)),
        "tangent": dict(good, tangent=np.ones((4, 3, 3, 3, 3)) + np.eye(9).reshape(
            1, 3, 3, 3, 3) * np.arange(9).reshape(1, 3, 3, 1, 1)),
        "grad_du": dict(good, grad_du=np.zeros((4, 3))),
        "fabric": dict(good, fabric=np.eye(3)),  # not configured
        "strss": dict(good, strss=1.0),           # unknown
        "worker": {k: v for k, v in good.items() if k != "worker"},
        "step": dict(good, step=np.full(4, 0.5)),
    }
    for name, rows in cases.items():
        with pytest.raises(S.SchemaError, match=name):
            w.append(rows)
    assert w.n_rows_pending == 0
    w.append(good)
    with pytest.raises(S.SchemaError, match="stress"):
        w.set_pending("stress", np.full((3, 3), np.inf))
    w.close()
    assert S.n_rows(tmp_path / "log.h5") == 4


def test_append_across_reopen(tmp_path):
    path = tmp_path / "log.h5"
    write_file(path, 5, diagnostics=("void_ratio",), attrs={"run_id": "r"})
    with pytest.raises(ValueError, match="diagnostics"):
        S.RecordWriter(path, diagnostics=("fabric",))
    with pytest.raises(ValueError, match="kind"):
        S.RecordWriter(path, "rve_history")
    with S.RecordWriter(path, attrs={"resumed": 1}) as w:  # diagnostics taken from the file
        assert w.diagnostics == ("void_ratio",) and w.n_rows_committed == 5
        w.append(solve_rows(3, step=1, diagnostics=("void_ratio",)))
    got = S.read_records(path, ["step"])
    assert got["step"].tolist() == [0] * 5 + [1] * 3
    assert S.read_attrs(path)["resumed"] == 1 and S.read_attrs(path)["run_id"] == "r"
    with pytest.raises(FileExistsError):
        S.RecordWriter(path, mode="x")
    write_file(path, 2)  # mode "w" starts over
    assert S.n_rows(path) == 2
    _edit(path, lambda f: f.attrs.__setitem__("kind", "something_else"))
    with pytest.raises(S.SchemaError, match="kind is 'something_else'"):
        S.RecordWriter(path)


def test_rows_beyond_committed_are_ignored_then_truncated(tmp_path):
    path = write_file(tmp_path / "log.h5", 4)
    with h5py.File(path, "a") as f:  # a write that died before n_rows_committed moved
        for name in f:
            f[name].resize(6, axis=0)
        f["stress"][4:] = np.nan
    with pytest.warns(UserWarning, match="beyond"):
        assert len(S.read_records(path)["stress"]) == 4
    report = S.validation_report(path)
    assert report.valid and report.n_rows == 4
    assert any("beyond" in w for w in report.warnings)
    with S.RecordWriter(path) as w:
        assert w.n_rows_committed == 4
    with h5py.File(path, "r") as f:
        assert all(f[name].shape[0] == 4 for name in f)


def test_interrupted_commit_is_hidden_and_rolled_back(tmp_path):
    """A commit killed half-way leaves a journal: readers see the old file, writers undo it."""
    path = write_file(tmp_path / "log.h5", 5)
    before = S.read_records(path)
    jf = _journal.JournaledFile(path)  # a session that is never committed
    with h5py.File(jf, "r+") as f:
        for name in list(f):
            f[name].resize(9, axis=0)
        f["stress"][5:] = 7.0
        f["stress"][0] = 99.0        # rewrites a committed chunk in place
        f.attrs[S.N_ROWS_ATTR] = 9
    os.close(jf._fd)  # "kill": the session ends without its journal being deleted
    os.close(jf._jfd)
    assert os.path.exists(f"{path}.journal")
    with pytest.warns(UserWarning, match="interrupted commit"):
        got = S.read_records(path)
    np.testing.assert_array_equal(got["stress"], before["stress"])
    report = S.validation_report(path)
    assert report.valid and report.n_rows == 5, report.summary()
    with pytest.warns(UserWarning, match="rolled back"):
        w = S.RecordWriter(path)
    assert not os.path.exists(f"{path}.journal") and w.n_rows_committed == 5
    w.append(solve_rows(2, step=1))
    w.close()
    got = S.read_records(path)
    np.testing.assert_array_equal(got["stress"][:5], before["stress"])
    assert got["step"].tolist() == [0] * 5 + [1] * 2


def test_failed_commit_leaves_file_and_buffer(tmp_path, monkeypatch):
    path = write_file(tmp_path / "log.h5", 3)
    w = S.RecordWriter(path)
    w.append(solve_rows(2, step=1))

    def boom(*a, **k):
        raise OSError("disk full")
    monkeypatch.setattr(S.records, "_set_user_attrs", boom)
    with pytest.raises(OSError, match="disk full"):
        w.commit()
    monkeypatch.undo()
    assert S.n_rows(path) == 3 and S.validate(path) == [] and w.n_rows_pending == 2
    assert w.commit() == 5


# ----------------------------------------------------------------------------- validator
def _edit(path, fn):
    with h5py.File(path, "a") as f:
        fn(f)
    return path


def _recreate(f, name, data, units):
    del f[name]
    ds = f.create_dataset(name, data=data)
    ds.attrs["units"] = units


DEFECTS = {
    # name: (edit, variable named in the message, text expected in the message)
    "wrong shape": (lambda f: _recreate(f, "stress", np.zeros((10, 9)), "Pa"),
                    "stress", "expected shape (n, 3, 3), found (10, 9)"),
    "missing variable": (lambda f: f.__delitem__("tangent"), "tangent",
                         "required variable missing"),
    "wrong units": (lambda f: f["stress"].attrs.__setitem__("units", "kPa"), "stress",
                    "expected units 'Pa', found 'kPa'"),
    "wrong dtype": (lambda f: _recreate(f, "step", np.zeros(10, np.float32), ""), "step",
                    "expected dtype int64, found float32"),
    "NaN stress": (lambda f: f["stress"].__setitem__((3, 0, 0), np.nan), "stress",
                   "expected finite values, found NaN/inf in 1 row(s) (first row 3)"),
    "inf tangent": (lambda f: f["tangent"].__setitem__((9, 0, 0, 0, 0), np.inf), "tangent",
                    "first row 9"),
    "asymmetric tangent (major)": (
        lambda f: f["tangent"].__setitem__((2, 0, 0, 1, 1), f["tangent"][2, 0, 0, 1, 1] + 1e6),
        "tangent", "expected major symmetry D_ijkl = D_klij within rtol 1e-06"),
    "asymmetric tangent (minor)": (
        lambda f: f["tangent"].__setitem__((2, 0, 1, 2, 2), f["tangent"][2, 0, 1, 2, 2] + 1e6),
        "tangent", "expected minor symmetry D_ijkl = D_jikl"),
    "wrong schema major": (lambda f: f.attrs.__setitem__("schema_version", "2.0"),
                           "schema_version", "expected major version 1"),
    "no schema version": (lambda f: f.attrs.__delitem__("schema_version"), "schema_version",
                          "found none"),
    "unknown variable": (lambda f: f.create_dataset("stres", data=np.zeros((10, 3, 3))),
                         "stres", "unknown variable for kind 'rve_solve'"),
    "unknown kind": (lambda f: f.attrs.__setitem__("kind", "rve_solv"), "kind",
                     "expected one of rve_solve, rve_history, coupled_run_results, "
                     "found 'rve_solv'"),
    "too few rows": (lambda f: f.attrs.__setitem__(S.N_ROWS_ATTR, 12), "stress",
                     "expected at least n_rows_committed=12 rows, found 10"),
    "asymmetric fabric": (lambda f: f["fabric"].__setitem__((1, 0, 1), 0.2), "fabric",
                          "expected symmetry X_ij = X_ji"),
}


@pytest.mark.parametrize("defect", list(DEFECTS))
def test_validator_names_variable_and_expectation(tmp_path, defect):
    edit, name, text = DEFECTS[defect]
    path = write_file(tmp_path / "log.h5", 10, diagnostics=("fabric",))
    assert S.validate(path) == []
    _edit(path, edit)
    problems = S.validate(path)
    assert problems, defect
    hits = [p for p in problems if p.startswith(name + ":") and text in p]
    assert hits, f"{defect}: no problem naming {name!r} with {text!r} in {problems}"
    with pytest.raises(S.SchemaError, match=name):
        S.validate_or_raise(path)


def test_newer_minor_tolerates_unknown_variables(tmp_path):
    path = write_file(tmp_path / "log.h5", 3)
    _edit(path, lambda f: (f.attrs.__setitem__("schema_version", "1.9"),
                           f.create_dataset("new_thing", data=np.zeros(3))))
    report = S.validation_report(path)
    assert report.valid and any("new_thing" in w for w in report.warnings)


def test_validate_not_a_file(tmp_path):
    """No data file at all: one line naming the path, why, and what validate takes."""
    (tmp_path / "junk.h5").write_text("not hdf5")
    with h5py.File(tmp_path / "plain.h5", "w") as f:  # HDF5, but no schema attributes
        f["x"] = np.zeros(3)
    for name, why in [("nope.h5", "no such file"), ("junk.h5", "not an HDF5/netCDF4 file"),
                      ("plain.h5", "no kind/schema_version root attribute"),
                      (".", "is a directory")]:
        path = tmp_path / name
        for call in (S.validate, S.validation_report, S.validate_or_raise):
            with pytest.raises(S.NotValidatable) as err:
                call(path)
            msg = str(err.value)
            assert "\n" not in msg and msg.startswith(f"{path}: {why}"), msg
            assert all(k in msg for k in S.kinds()) and "results.nc" in msg, msg
    assert issubclass(S.NotValidatable, S.SchemaError)


def test_main_validate_output_and_exit_codes(tmp_path, capsys):
    good = write_file(tmp_path / "good.h5", 4)
    assert S.main_validate([str(good)]) == 0
    assert capsys.readouterr().out.strip() == \
        f"{good}: valid (4 rows, schema {S.SCHEMA_VERSION}, kind rve_solve)"
    bad = _edit(write_file(tmp_path / "bad.h5", 4),
                lambda f: f["stress"].attrs.__setitem__("units", "MPa"))
    assert S.main_validate([str(good), str(bad)]) == 1
    out = capsys.readouterr().out
    assert f"{bad}: invalid (1 problem(s))" in out and "stress: expected units 'Pa'" in out


def test_tangent_symmetry_tolerance_is_relative(tmp_path):
    rng = np.random.default_rng(3)
    d = symmetric_tangent(rng, 2)
    scale = np.abs(d).max()
    rows = solve_rows(2)
    ok = d.copy()
    ok[:, 0, 0, 1, 1] += 0.1 * S.SYMMETRY_RTOL * scale   # under the tolerance
    S.RecordWriter(tmp_path / "a.h5").append(dict(rows, tangent=ok))
    bad = d.copy()
    bad[:, 0, 0, 1, 1] += 10 * S.SYMMETRY_RTOL * scale   # over it
    with pytest.raises(S.SchemaError, match="major symmetry"):
        S.RecordWriter(tmp_path / "b.h5").append(dict(rows, tangent=bad))


# ----------------------------------------------------------------------------- xarray
def test_to_xarray_dims_and_attrs(tmp_path):
    path = write_file(tmp_path / "log.h5", 6, diagnostics=("mean_rotation", "void_ratio"),
                      attrs={"run_id": "r9"})
    ds = S.to_xarray(path)
    assert isinstance(ds, xr.Dataset)
    assert ds["stress"].dims == ("record", "i", "j")
    assert ds["tangent"].dims == ("record", "i", "j", "k", "l")
    assert ds["gauss_xyz"].dims == ("record", "i") and ds["mean_rotation"].dims == ("record", "i")
    assert ds["step"].dims == ("record",) and ds.sizes["record"] == 6
    assert ds["stress"].attrs["units"] == "Pa" and "Love" in ds["stress"].attrs["description"]
    assert ds["mean_rotation"].attrs["units"] == "rad"
    assert ds.attrs["kind"] == "rve_solve" and ds.attrs["run_id"] == "r9"
    assert S.check_dataset(ds) == []
    sub = S.to_xarray(path, ["stress"], where={"gauss_point": [1, 2]})
    assert list(sub.data_vars) == ["stress"] and sub.sizes["record"] == 2
    assert any("required variable missing" in p for p in S.check_dataset(sub))


# ----------------------------------------------------------------------------- histories
def ctc_history(n=6):
    """A drained-CTC-like history: z compressed, lateral at 100 kPa."""
    ea = np.linspace(0.0, 0.02, n)
    strain = np.zeros((n, 3, 3))
    strain[:, 2, 2] = -ea
    strain[:, 0, 0] = strain[:, 1, 1] = 0.3 * ea
    stress = np.broadcast_to(-1e5 * np.eye(3), (n, 3, 3)).copy()
    stress[:, 2, 2] -= 2e5 * ea / 0.02
    return {"stress": stress, "strain": strain}


def test_history_dataset_round_trip_netcdf(tmp_path):
    data = ctc_history()
    data["fabric"] = np.broadcast_to(np.eye(3) / 3, (6, 3, 3))
    data["dem_steps"] = np.arange(6) * 100
    data["deviator"] = S.axial_deviator(data["stress"])
    ds = S.history_dataset(data, {"scene": "ctc", "rve_id": "a1b2"})
    assert ds["stress"].dims == ("increment", "i", "j") and ds["p"].dims == ("increment",)
    assert ds.attrs["kind"] == "rve_history" and ds.attrs["schema_version"] == S.SCHEMA_VERSION
    # compression positive invariants of a compressed sample
    assert ds["p"][0] == pytest.approx(1e5) and (ds["axial_strain"][1:] > 0).all()
    assert (ds["volumetric_strain"][1:] > 0).all() and (ds["deviator"][1:] > 0).all()
    assert ds["q"][-1] == pytest.approx(2e5)
    path = tmp_path / "rve_test.nc"
    ds.to_netcdf(path, engine="h5netcdf")
    report = S.validation_report(path)
    assert report.valid, report.summary()
    assert report.summary() == f"{path}: valid (6 rows, schema {S.SCHEMA_VERSION}, kind rve_history)"
    back = S.open_history(path)
    np.testing.assert_allclose(back["stress"].values, data["stress"])
    assert back["strain"].attrs["units"] == "1" and back.attrs["scene"] == "ctc"


def test_history_checks(tmp_path):
    ds = S.history_dataset(ctc_history())
    flipped = ds.copy()
    flipped["p"] = -flipped["p"]  # tension-positive p: the classic sign slip
    assert any(p.startswith("p: expected -tr(stress)/3 (compression positive)")
               for p in S.check_dataset(flipped))
    missing = ds.drop_vars("q")
    assert any(p.startswith("q: required variable missing") for p in S.check_dataset(missing))
    wrong_dims = ds.rename_dims({"i": "row"})
    assert any("stress: expected dims ('increment', 'i', 'j')" in p
               for p in S.check_dataset(wrong_dims))
    units = ds.copy()
    units["p"].attrs["units"] = "kPa"
    assert any(p.startswith("p: expected units 'Pa', found 'kPa'") for p in S.check_dataset(units))
    nan = ds.copy(deep=True)
    nan["strain"][2, 0, 0] = np.nan
    assert any(p.startswith("strain: expected finite") for p in S.check_dataset(nan))
    assert any(p.startswith("kind:") for p in S.check_dataset(ds, "rve_solve"))
    with pytest.raises(KeyError, match="allowed"):
        S.history_dataset(dict(ctc_history(), tangent=np.zeros((6, 3, 3, 3, 3))))
    with pytest.raises(S.SchemaError, match="strain"):
        S.history_dataset({"stress": ctc_history()["stress"]})
    # a bad history file on disk is reported by the file validator too
    bad = ds.copy()
    bad["q"].attrs["units"] = "psi"
    bad.to_netcdf(tmp_path / "bad.nc", engine="h5netcdf")
    assert any(p.startswith("q: expected units 'Pa'") for p in S.validate(tmp_path / "bad.nc"))
    old = ds.copy()
    old.attrs["schema_version"] = "0.3"
    old.to_netcdf(tmp_path / "old.nc", engine="h5netcdf")
    assert any(p.startswith("schema_version: expected major version 1")
               for p in S.validate(tmp_path / "old.nc"))


def test_record_writer_refuses_history_kind(tmp_path):
    with pytest.raises(ValueError, match="history_dataset"):
        S.RecordWriter(tmp_path / "x.h5", "rve_history")


def test_no_imports_from_other_project_packages():
    import pathlib
    import re
    src = pathlib.Path(S.__file__).parent
    for py in src.glob("*.py"):
        text = py.read_text()
        assert not re.search(r"^\s*(from|import)\s+(coupled|rve_sampling|surrogate|studies)\b",
                             text, re.M), py
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        import importlib
        importlib.reload(S)


def test_docs_reference_lists_every_variable():
    import pathlib
    doc = (pathlib.Path(__file__).parents[1] / "docs" / "data_schema.md").read_text()
    for kind in S.kinds():
        section = doc.split(f"### Kind `{kind}`")[1].split("###")[0]
        for var in S.variables(kind):
            line = next((ln for ln in section.splitlines() if ln.startswith(f"| `{var.name}` |")),
                        None)
            assert line, f"{kind}.{var.name} missing from docs/data_schema.md"
            cells = [c.strip() for c in line.split("|")[1:-1]]
            assert cells[2] == var.dtype and cells[3] == (f"`{var.units}`" if var.units else "–")
            assert cells[4] == ("yes" if var.required else "optional"), var.name


def test_a_schema_1_0_file_stays_valid_under_1_1(tmp_path):
    """1.1 only added the optional tangent_before: files written as 1.0 still validate."""
    path = tmp_path / "old.h5"
    with S.RecordWriter(path, "rve_solve") as w:
        w.append(solve_rows(3))
    with h5py.File(path, "r+") as f:
        f.attrs["schema_version"] = "1.0"
    assert S.validate(path) == []
    assert len(S.read_records(path, ["stress"])["stress"]) == 3
