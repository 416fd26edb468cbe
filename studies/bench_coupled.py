"""Benchmark of coupled runs: resident RVEs against the authors' serialized transport.

    .venv/bin/python studies/bench_coupled.py [--steps 10] [--scene studies/scenes/default.toml]

Runs the scene's first ``--steps`` load steps (same increment size as the full scene) with
  1. resident RVEs, update = restore (the default: every Newton trial from the checkpoint),
  2. resident RVEs, update = incremental (corrections from the previous trial's state), with
     an in-memory RVE checkpoint every 10 commits (a restore replays the steps since),
  2b. the same with a checkpoint at every commit,
  3. the reference transport: whole serialized scenes shipped to the workers on every call,
     as the authors' FEMxDEM code does (update = restore by construction),
one after the other in this process, and prints wall seconds per load step, the ratio to the
serialized baseline, the share of the loop's wall time spent outside DEM stepping, and the
nominal stress difference of each variant to the restore run.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

import numpy as np
import xarray as xr

from coupled.run import run_scene
from coupled.scene import load_scene
from studies.cli import first_steps, packing_provider

VARIANTS = [
    ("resident, restore", {"rve.update": "restore", "parallel.transport": "resident"}),
    ("resident, incremental", {"rve.update": "incremental", "parallel.transport": "resident",
                               "rve.checkpoint_every": 10}),
    ("resident, incremental, checkpoint every commit",
     {"rve.update": "incremental", "parallel.transport": "resident", "rve.checkpoint_every": 1}),
    ("serialized (authors)", {"rve.update": "restore", "parallel.transport": "serialized"}),
]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=str(Path(__file__).parent / "scenes" / "default.toml"))
    ap.add_argument("--steps", type=int, default=10, help="load steps to run (0: all)")
    ap.add_argument("--out", default="runs/bench_coupled")
    ap.add_argument("--json", help="write the table as JSON here too")
    ap.add_argument("--only", type=int, nargs="+", metavar="K",
                    help="run only these variants (1-based, in the order above; the first one "
                         "run is the reference of the last column, the last the ratio's base)")
    a = ap.parse_args(argv)
    base = load_scene(a.scene)
    common = first_steps(base, a.steps)
    steps, strain = common["loading.steps"], common["loading.axial_strain"]
    rows, curves = [], {}
    provide = packing_provider(log=lambda m: None)
    variants = [VARIANTS[k - 1] for k in a.only] if a.only else VARIANTS
    for name, over in variants:
        sc = load_scene(a.scene, {**common, **over})
        out = Path(a.out) / re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")
        print(f"== {name}: {steps} steps to eps_a = {100 * strain:.2f} %", flush=True)
        t0 = time.perf_counter()
        s = run_scene(sc, out, provide, overwrite=True, log=lambda m: print("  " + m, flush=True)
                      if m.startswith("step") and m.split()[1].split("/")[0].isdigit()
                      and int(m.split()[1].split("/")[0]) % 5 == 0 else None)
        with xr.open_dataset(out / "results.nc", engine="h5netcdf") as ds:
            curves[name] = (ds.axial_strain.values.copy(), ds.axial_stress.values.copy())
        tb = s["time_breakdown"]
        rows.append(dict(variant=name, seconds_per_step=s["seconds_per_step"],
                         outside_share=s["outside_dem_stepping_share"], solves=s["dem_solves"],
                         dem_steps=s["dem_steps"], restores=s["restores"],
                         newton=float(np.mean(s["newton_iterations"])), transport=tb["transport"],
                         worker=tb["dem"], stepping=tb["dem_stepping"], completed=s["completed"],
                         wall=time.perf_counter() - t0))
    ref_e, ref_s = curves[variants[0][0]]
    peak = np.max(ref_s)
    for r in rows:
        e, sa = curves[r["variant"]]
        r["max_diff_of_peak"] = float(np.max(np.abs(np.interp(ref_e, e, sa) - ref_s)) / peak)
    base_t = rows[-1]["seconds_per_step"]
    print("\n| variant | s / load step | vs serialized | outside DEM stepping | DEM solves | "
          "DEM steps | restores | Newton its/step | transport s | max |Δσ_a| / peak |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['variant']} | {r['seconds_per_step']:.2f} | {r['seconds_per_step'] / base_t:.2f} | "
              f"{100 * r['outside_share']:.1f} % | {r['solves']} | {r['dem_steps']} | {r['restores']} | "
              f"{r['newton']:.1f} | {r['transport']:.1f} | {100 * r['max_diff_of_peak']:.1f} % |")
    print(f"\nscene {a.scene}, first {steps} load steps, {base.specimen.elements} elements, "
          f"{base.rve.particles}-particle RVEs, backend {base.parallel.backend}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
