"""Benchmark of the surrogate warm start (issue 6): the pure coupled run and the warm-started
one of the same scene, side by side in one process, then ``femxdem compare`` on the pair.

    .venv/bin/python studies/bench_surrogate.py --model runs/model.pt [--steps 0]
        [--scene studies/scenes/bench.toml] [--out runs/bench_surrogate]

The model must come from ``femxdem dataset`` + ``femxdem train`` (not from this scene's own
log). Prints the comparison's verdict line; the report is ``OUT/compare/report.md``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from coupled.run import run_scene
from coupled.scene import load_scene
from rve_sampling.packing import packing_provider
from studies.bench_coupled import first_steps
from studies.compare import compare


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True, help="MODEL.pt from femxdem train")
    ap.add_argument("--scene", default=str(Path(__file__).parent / "scenes" / "bench.toml"))
    ap.add_argument("--steps", type=int, default=0, help="first load steps only (0: all)")
    ap.add_argument("--out", default="runs/bench_surrogate")
    a = ap.parse_args(argv)
    from data_schema import SCHEMA_VERSION
    from surrogate import Predictor
    predictor = Predictor.load(a.model)
    predictor.check_schema(SCHEMA_VERSION)   # refused before any DEM runs
    sc = load_scene(a.scene, first_steps(load_scene(a.scene), a.steps))
    out = Path(a.out)
    provide = packing_provider(log=lambda m: None)
    for name, pred in (("pure", None), ("surrogate", predictor)):
        print(f"== {name} run of {sc.scene.name}: {sc.loading.steps} steps", flush=True)
        s = run_scene(sc, out / name, provide, predictor=pred, overwrite=True,
                      log=lambda m: print("  " + m, flush=True) if m.startswith("run ") or
                      m.startswith(sc.scene.name) else None)
        print(f"   {s['wall_seconds']:.0f} s, {s['dem_solves']} DEM solves", flush=True)
    r = compare(out / "pure", out / "surrogate", out / "compare", overwrite=True)
    print(r["verdict"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
