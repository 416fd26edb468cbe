"""One element against one RVE (issue 4's check of the coupling, Fig. 6's open circles).

    .venv/bin/python studies/single_element.py [--steps-per-strain 1e5 3e5] [--load-steps 10 20]

One 20-node element with smooth platens, all 8 Gauss points the same 300-particle packing: a
homogeneous drained CTC whose Gauss points must follow the pure-DEM CTC of that packing run at
the same DEM steps per unit strain. Prints, per setting, the mean and max |Δq| over the load
steps and the peaks, as fractions of the pure-RVE peak q.
"""
from __future__ import annotations

import argparse
import itertools
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SCENE = """
[specimen]
size = [0.05, 0.05, 0.05]
elements = [1, 1, 1]
[rve]
particles = {particles}
void_ratio = 0.528
seed = {seed}
update = "{update}"
steps_per_strain = {spe}
[loading]
platens = "smooth"
axial_strain = {strain}
steps = {steps}
[parallel]
backend = "serial"
[outputs]
fields = ["stress"]
track = [0, 1, 2, 3, 4, 5, 6, 7]
vtk = false
figures = false
log = false
checkpoint_every = 0
"""


def compare(*, spe=1e5, steps=10, strain=0.01, update="restore", particles=300, seed=1,
            work=None) -> dict:
    """Coupled single element vs pure RVE: mean/max |Δq| and peaks, relative to the RVE peak."""
    import xarray as xr
    from coupled.dem.element_tests import ElementTest, run_element_test
    from coupled.dem.rve import RVE
    from coupled.run import run_scene
    from coupled.scene import scene_from_text
    from rve_sampling.packing import packing_provider, prepare_packing, spec_from_section
    provide = packing_provider(log=lambda m: None)
    sc = scene_from_text(SCENE.format(particles=particles, seed=seed, update=update, spe=spe,
                                      strain=strain, steps=steps))
    work = Path(work or tempfile.mkdtemp(prefix="single_element_"))
    t0 = time.perf_counter()
    run_scene(sc, work, provide, log=lambda m: None, overwrite=True)
    wall = time.perf_counter() - t0
    with xr.open_dataset(work / "results.nc", engine="h5netcdf") as ds:
        ea, q_fem = ds.axial_strain.values.copy(), ds.gp_q.values.mean(axis=1)
    packing = prepare_packing(spec_from_section(sc.rve, sc.rve.void_ratio, sc.rve.seed))
    rve = RVE(packing.path, steps_per_strain=spe)
    h = run_element_test(rve, ElementTest(path="ctc", axial_strain=strain, steps_per_strain=spe))
    rve.close()
    q_rve = np.interp(ea, h["axial_strain"], h["q"])
    peak = float(h["q"].max())
    d = np.abs(q_fem - q_rve)[1:]   # step 0 is the common initial state
    return dict(spe=spe, steps=steps, update=update, mean=float(d.mean() / peak),
                max=float(d.max() / peak), peak_rve=peak, peak_fem=float(q_fem.max()),
                peak_diff=float(abs(q_fem.max() - peak) / peak), wall=wall)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps-per-strain", type=float, nargs="+", default=[1e5, 3e5])
    ap.add_argument("--load-steps", type=int, nargs="+", default=[10, 20])
    ap.add_argument("--update", nargs="+", default=["restore"], choices=["restore", "incremental"])
    ap.add_argument("--strain", type=float, default=0.01)
    a = ap.parse_args(argv)
    rows = []
    for spe, steps, upd in itertools.product(a.steps_per_strain, a.load_steps, a.update):
        r = compare(spe=spe, steps=steps, strain=a.strain, update=upd)
        rows.append(r)
        print(f"spe={spe:.0e} steps={steps} {upd}: mean {100 * r['mean']:.1f} %, "
              f"peak diff {100 * r['peak_diff']:.1f} %  ({r['wall']:.0f} s)", flush=True)
    print("\n| steps per unit strain | load steps | update | mean |Δq| / peak | max |Δq| / peak "
          "| peak q: RVE test / coupled (kPa) | peak difference |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['spe']:.0e} | {r['steps']} | {r['update']} | {100 * r['mean']:.1f} % | "
              f"{100 * r['max']:.1f} % | {r['peak_rve'] / 1e3:.1f} / {r['peak_fem'] / 1e3:.1f} | "
              f"{100 * r['peak_diff']:.1f} % |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
