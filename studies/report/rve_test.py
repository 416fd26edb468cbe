"""``femxdem rve-test``: a pure-DEM element test on one prepared RVE (Fig. 6 open circles).

Writes ``rve_test.nc`` (schema kind ``rve_history``) and ``rve_test.png`` (q, or σ_a − σ_r in
extension, and ε_v against ε_a; compression positive, kPa and %).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from coupled.dem.element_tests import ElementTest, run_element_test
from coupled.dem.rve import RVE
from data_schema import history_dataset
from data_schema.invariants import axial_deviator
from rve_sampling.packing import PackingSpec, prepare_packing

from coupled.figures import figure, save


def run_rve_test(spec: PackingSpec, test: ElementTest, out: Path, diagnostics=(),
                 log=print) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    packing = prepare_packing(spec, log=log)
    log(f"packing {packing.id}: {spec.n_particles} particles, e0={packing.void_ratio:.4f}, "
        f"p0={packing.pressure:.0f} Pa ({'cache' if packing.from_cache else 'prepared'})")
    rve = RVE(packing.path, steps_per_strain=test.steps_per_strain)
    last = [0.0]

    def progress(frac):
        if frac - last[0] >= 0.1 or frac >= 1.0:
            last[0] = frac
            el = time.perf_counter() - t0
            log(f"  {test.path}: {100 * min(frac, 1):5.1f}% of |eps_a|={test.axial_strain}, "
                f"{el:.1f} s")

    hist = run_element_test(rve, test, diagnostics=diagnostics, progress=progress)
    rve.close()
    data = {k: hist[k] for k in ("stress", "strain", "volumetric_strain", "deviator",
                                 "dem_steps", *diagnostics)}
    attrs = {"path": test.path, "confining": test.confining,
             "steps_per_strain": test.steps_per_strain, "packing_id": packing.id,
             "packing_void_ratio": packing.void_ratio, "dem_steps": int(hist["dem_steps"][-1]),
             "spec": json.dumps(_spec_dict(spec))}
    ds = history_dataset(data, attrs)
    ds.to_netcdf(out / "rve_test.nc", engine="h5netcdf")
    plot_history(ds, out / "rve_test.png", title=f"RVE {test.path.upper()}, "
                 f"{spec.n_particles} particles, e0={packing.void_ratio:.3f}")
    summary = {"path": test.path, "peak_q": float(np.max(ds.q)),
               "deviator_extreme": float(_extreme(axial_deviator(ds.stress.values), test.path)),
               "final_volumetric_strain": float(ds.volumetric_strain[-1]),
               "dem_steps": int(hist["dem_steps"][-1]), "seconds": time.perf_counter() - t0}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    log(f"wrote {out / 'rve_test.nc'} and {out / 'rve_test.png'}")
    return summary


def _extreme(dev, path):
    return np.min(dev) if path == "cte" else np.max(dev)


def _spec_dict(spec):
    from dataclasses import asdict
    return asdict(spec)


def plot_history(ds, path, title="", label=None):
    """q (σ_a − σ_r for extension) and ε_v against ε_a, compression positive."""
    fig, (a1, a2) = figure(2)
    ea = 100 * ds.axial_strain.values
    dev = axial_deviator(ds.stress.values) / 1e3
    a1.plot(ea, dev, lw=1.2, label=label)
    a1.axhline(0, color="k", lw=0.5)
    a1.set_xlabel("axial strain ε_a (%)")
    a1.set_ylabel("deviator σ_a − σ_r (kPa)")
    a2.plot(ea, 100 * ds.volumetric_strain.values, lw=1.2, label=label)
    a2.axhline(0, color="k", lw=0.5)
    a2.set_xlabel("axial strain ε_a (%)")
    a2.set_ylabel("volumetric strain ε_v (%)  (compression +)")
    a1.set_title(title, fontsize=9)
    for a in (a1, a2):
        a.grid(alpha=0.3)
    save(fig, path)
