"""Pure-DEM element tests on a real 300-particle dense RVE (the open circles of Fig. 6)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from coupled.dem.element_tests import ElementTest, run_element_test
from coupled.dem.rve import RVE
from data_schema.invariants import axial_deviator, mean_stress


def smooth(x, ea, width=0.005):
    """Moving average over an axial-strain window (the 300-particle response is noisy)."""
    step = np.median(np.abs(np.diff(ea)))
    n = max(1, int(round(width / step)))
    return np.convolve(x, np.ones(n) / n, mode="valid"), ea[n // 2: n // 2 + len(x) - n + 1]


@pytest.fixture(scope="module")
def histories(dense300):
    out = {}
    for path in ("ctc", "cte", "pbc"):
        rve = RVE(dense300.path)
        out[path] = run_element_test(rve, ElementTest(path=path, axial_strain=0.08))
        rve.close()
    return out


def test_ctc_peaks_softens_and_dilates(histories):
    h = histories["ctc"]
    ea = h["axial_strain"]
    assert ea[-1] == pytest.approx(0.08, abs=2e-4)
    lateral = -h["stress"][:, :2, :2].diagonal(axis1=1, axis2=2)
    assert np.abs(lateral - 1e5).max() < 0.08e5  # the servo holds the confining pressure
    dev, e = smooth(axial_deviator(h["stress"]), ea)
    peak = dev[e < 0.05].max()
    residual = dev[e > 0.07].mean()
    assert peak > 1.5e5 and residual < 0.87 * peak, (peak, residual)
    ev = h["volumetric_strain"]
    assert ev[: len(ev) // 20].max() >= 0  # initial contraction...
    assert ev[-1] < -0.02                   # ...then dilation (compression positive)


def test_cte_falls_to_an_extension_minimum(histories):
    h = histories["cte"]
    ea = h["axial_strain"]
    assert ea[-1] == pytest.approx(-0.08, abs=2e-4)
    dev = axial_deviator(h["stress"])
    i = int(np.argmin(dev))
    assert dev[i] < -0.5e5                    # σ_a falls well below the confining 100 kPa
    assert abs(ea[i]) < 0.05 and -h["stress"][i, 2, 2] > 0  # but stays compressive
    assert h["volumetric_strain"][-1] < 0     # dense packing dilates in extension too


def test_pbc_keeps_plane_strain_and_peaks_above_ctc(histories):
    h = histories["pbc"]
    assert np.abs(h["strain"][:, 1, 1]).max() < 1e-9
    assert np.abs(-h["stress"][:, 0, 0] - 1e5).max() < 0.08e5
    d_pbc, e_pbc = smooth(axial_deviator(h["stress"]), h["axial_strain"])
    d_ctc, _ = smooth(axial_deviator(histories["ctc"]["stress"]), histories["ctc"]["axial_strain"])
    assert d_pbc.max() > d_ctc.max()          # the paper's Fig. 6 ordering
    assert e_pbc[np.argmax(d_pbc)] < 0.03     # and it peaks early


def test_history_follows_eq7_eq8(histories):
    h = histories["ctc"]
    np.testing.assert_allclose(h["p"], mean_stress(h["stress"]))
    # ε_v is −ΔV/V₀ of the cell; −tr ε (eq. 8) agrees with it to second order in the strain
    ev_small = -np.trace(h["strain"], axis1=1, axis2=2)
    assert np.abs(h["volumetric_strain"] - ev_small).max() < 2 * 0.08 ** 2


def test_cli_rve_test_writes_valid_history_and_png(tmp_path, packing_cache):
    env = dict(os.environ)
    exe = Path(sys.executable).with_name("femxdem")
    out = tmp_path / "ctc"
    r = subprocess.run([str(exe), "rve-test", "--path", "cte", "--particles", "60", "--void-ratio",
                        "0.6", "--strain", "0.01", "--out", str(out)], env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert (out / "rve_test.png").stat().st_size > 10_000
    v = subprocess.run([str(exe), "validate", str(out / "rve_test.nc")], capture_output=True,
                       text=True, timeout=120)
    assert v.returncode == 0, v.stdout + v.stderr
    import xarray as xr
    with xr.open_dataset(out / "rve_test.nc", engine="h5netcdf") as ds:
        for name in ("axial_strain", "p", "q", "volumetric_strain"):
            assert name in ds and np.all(np.isfinite(ds[name]))
        assert float(ds.axial_strain[-1]) == pytest.approx(-0.01, abs=2e-4)
        assert ds.p.attrs["units"] == "Pa"


def test_cli_refuses_bad_input_before_any_dem(tmp_path):
    exe = Path(sys.executable).with_name("femxdem")
    r = subprocess.run([str(exe), "rve-test", "--particles", "4", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "rve.particles" in r.stderr
    assert not (tmp_path / "rve_test.nc").exists()
