"""The pure-RVE references of coupled runs (Fig. 6, open circles): a study step.

For each distinct [rve] packing and loading among the runs, the element test of
``studies/report/rve_test.py`` (same confining pressure and DEM steps per unit strain) to the
runs' largest final |ε_a|, written to ``OUT/rve_reference/<path>/`` (``rve_test.nc``,
``reference.json`` = what it was made for). A folder whose ``reference.json`` matches is
reused, so a second report runs no DEM; so is one a run folder holds in its own
``rve_reference/`` (a localization record's), copied. ``femxdem report`` reads these folders
(:func:`read_reference`) and calls :func:`make_references` only when asked (its default;
``--no-rve-reference`` skips both).

``python -m studies.report.rve_reference RUN_DIR... --out DIR`` makes them without a report.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

FOLDER = "rve_reference"


def reference_key(run, strain: float) -> dict:
    """What a reference is made for: loading, strain, confining, DEM steps per unit strain
    and the [rve] packing spec of the run's scene."""
    from .runs import packing_spec
    spec = packing_spec(run.scene)
    return {"path": run.test, "strain": round(float(strain), 6),
            "confining": float(run.scene.loading.confining),
            "steps_per_strain": float(run.scene.rve.steps_per_strain),
            "spec": json.loads(json.dumps(asdict(spec), default=list))}


def wanted_references(runs) -> list[tuple[dict, object]]:
    """One (key, run) per distinct packing and loading among ``runs``, at their largest final
    |ε_a| (runs that did not move are left out)."""
    wanted: dict[str, tuple[dict, object]] = {}
    for run in runs:
        strain = float(np.abs(run.res["axial_strain"]).max())
        if strain <= 0:
            continue
        key = reference_key(run, strain)
        ident = json.dumps({k: v for k, v in key.items() if k != "strain"}, sort_keys=True)
        if ident not in wanted or wanted[ident][0]["strain"] < key["strain"]:
            wanted[ident] = (key, run)
    return list(wanted.values())


def _cached(folder: Path, key: dict) -> bool:
    meta = folder / "reference.json"
    return (folder / "rve_test.nc").exists() and meta.exists() \
        and json.loads(meta.read_text()) == key


def _stored_with(runs, key: dict) -> Path | None:
    """The element test with exactly ``key`` that a run folder holds in its own
    ``rve_reference/`` (a localization record does), or None."""
    for run in runs:
        for meta in sorted((Path(run.dir) / FOLDER).glob("*/reference.json")):
            if _cached(meta.parent, key):
                return meta.parent
    return None


def make_references(runs, out, log=print) -> list[tuple[Path, bool]]:
    """Run (or find) the reference of every :func:`wanted_references` under
    ``out/rve_reference/``: [(folder, cached)]. The first of a loading is ``<path>``, others
    ``<path>-<spec hash>``."""
    from coupled.dem.element_tests import ElementTest
    from .runs import packing_spec
    from .rve_test import run_rve_test
    made, used = [], set()
    for key, run in wanted_references(runs):
        name = key["path"]
        if name in used:
            digest = hashlib.sha256(json.dumps(key["spec"], sort_keys=True).encode()).hexdigest()
            name = f"{key['path']}-{digest[:8]}"
        used.add(name)
        folder = Path(out) / FOLDER / name
        cached = _cached(folder, key)
        stored = None if cached else _stored_with(runs, key)
        if cached:
            log(f"pure-RVE reference {key['path'].upper()}: cached in {folder}")
        elif stored is not None:
            # a record carries the element test it was measured with: the same key is the
            # same DEM run, so it is copied rather than run again
            log(f"pure-RVE reference {key['path'].upper()}: the one stored in {stored}")
            shutil.rmtree(folder, ignore_errors=True)
            shutil.copytree(stored, folder)
            cached = True
        else:
            log(f"pure-RVE reference {key['path'].upper()} to |eps_a| = {key['strain']:.4g} "
                f"({run.scene.rve.particles} particles) -> {folder}")
            shutil.rmtree(folder, ignore_errors=True)
            # the element test stops short of 50 % strain, where a cell may invert
            test = ElementTest(path=key["path"], axial_strain=min(key["strain"], 0.49),
                               confining=key["confining"], steps_per_strain=key["steps_per_strain"])
            run_rve_test(packing_spec(run.scene), test, folder, log=lambda m: None)
            (folder / "reference.json").write_text(json.dumps(key, indent=1))
        made.append((folder, cached))
    return made


def read_reference(folder: Path, cached: bool = True) -> dict:
    """One reference folder read back: σ_a = −σ_zz of the cell (compression positive)
    against ε_a, the packing's particles and achieved e₀."""
    import xarray as xr
    key = json.loads((folder / "reference.json").read_text())
    with xr.open_dataset(folder / "rve_test.nc", engine="h5netcdf") as ds:
        return {"path": key["path"], "folder": folder, "cached": cached,
                "axial_strain": ds.axial_strain.values,
                "axial_stress": -ds.stress.values[:, 2, 2],
                "particles": key["spec"]["n_particles"],
                "void_ratio": float(ds.attrs.get("packing_void_ratio", np.nan))}


def rve_reference(runs, out, log=print) -> list[dict]:
    """:func:`make_references`, then each read back (:func:`read_reference`)."""
    return [read_reference(f, cached) for f, cached in make_references(runs, out, log=log)]


def main(argv=None) -> int:
    from .runs import load_run
    ap = argparse.ArgumentParser(prog="python -m studies.report.rve_reference",
                                 description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run folders made by `femxdem run`")
    ap.add_argument("--out", required=True, type=Path, help="report folder")
    args = ap.parse_args(argv)
    for ref in rve_reference([load_run(d) for d in args.runs], args.out):
        print(f"{ref['folder']}: {ref['path'].upper()} to |eps_a| = "
              f"{np.abs(ref['axial_strain']).max():.4g}{' (cached)' if ref['cached'] else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
