"""Benchmark of the RVE engine: DEM steps/s, particle-steps/s, checkpoint and restore cost,
and what a packing request served from the cache costs.

    .venv/bin/python -m studies.bench rve [--sizes 100,300,1000] [--steps 2000]

One core (OMP_NUM_THREADS=1). Packings come from the cache (prepared on the first run).
Medians of repeats; the machine is shared, so read ratios rather than absolute numbers.
"""
from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from coupled.dem.rve import RVE  # noqa: E402
from rve_sampling.packing import PackingSpec, prepare_packing  # noqa: E402


def timed(fn, repeats):
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return statistics.median(out)


def dense_void_ratio(n: int) -> float:
    """The paper's dense e0 = 0.528; a 100-particle periodic cell cannot pack below ~0.55."""
    return 0.528 if n >= 300 else 0.56


def bench(n: int, steps: int, repeats: int) -> dict:
    packing = prepare_packing(PackingSpec(n_particles=n, void_ratio=dense_void_ratio(n), seed=1),
                              log=lambda m: print("   ", m, flush=True))
    t_cached = timed(lambda: prepare_packing(packing.spec), repeats)  # no DEM: the cache
    rve = RVE(packing.path)
    contacts = len(rve.contacts())
    g = np.zeros((3, 3))
    g[2, 2] = -steps / rve.steps_per_strain  # an increment of `steps` DEM steps
    rve.checkpoint()
    t_step = timed(lambda: rve.run_steps(steps), repeats) / steps
    t_solve = timed(lambda: (rve.restore(), rve.solve(g)), repeats)
    t_ckpt = timed(rve.checkpoint, repeats)
    t_restore = timed(rve.restore, repeats)
    t_first = timed(lambda: (rve.restore(), rve.run_steps(1)), repeats) - t_restore
    t_bytes = timed(lambda: rve.from_bytes(rve.to_bytes()), repeats)
    t_st = timed(rve.stress_and_tangent, repeats)
    rve.close()
    return dict(n=n, contacts=contacts, steps_s=1 / t_step, particle_steps_s=n / t_step,
                step_ms=1e3 * t_step, solve_s=t_solve, ckpt_ms=1e3 * t_ckpt,
                restore_ms=1e3 * t_restore, first_step_ms=1e3 * t_first,
                bytes_roundtrip_ms=1e3 * t_bytes, stress_tangent_ms=1e3 * t_st,
                cached_packing_ms=1e3 * t_cached)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--sizes", default="100,300,1000")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args(argv)
    rows = [bench(int(n), a.steps, a.repeats) for n in a.sizes.split(",")]
    hdr = ("particles", "contacts", "DEM steps/s", "particle-steps/s", "ms/step",
           "checkpoint ms", "restore ms", "1st step after restore ms",
           "serialize+load ms", "stress+tangent ms", "cached packing ms")
    print("\n| " + " | ".join(hdr) + " |")
    print("|" + "---|" * len(hdr))
    for r in rows:
        print(f"| {r['n']} | {r['contacts']} | {r['steps_s']:.0f} | {r['particle_steps_s']:.3g} | "
              f"{r['step_ms']:.3f} | {r['ckpt_ms']:.1f} | {r['restore_ms']:.1f} | "
              f"{r['first_step_ms']:.1f} | {r['bytes_roundtrip_ms']:.1f} | "
              f"{r['stress_tangent_ms']:.2f} | {r['cached_packing_ms']:.1f} |")
    print(f"\nmedian of {a.repeats} repeats, {a.steps} steps per timing, one core")


if __name__ == "__main__":
    main()
