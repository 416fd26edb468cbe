"""Resident memory of RVEs in a worker: what coupled/resources.py's RVE_BYTES_MEASURED and
WORKER_BASE_BYTES were measured with.

    .venv/bin/python -m studies.bench memory [PARTICLES] [RVES]    (default 300 40)

This process holds ``RVES`` RVEs of a dense ``PARTICLES``-particle packing (seed 1), each
loaded, checkpointed in memory once and stepped once (what a worker holds between rounds);
printed: the RSS growth per RVE and the base RSS (YADE booted, one scene). It loads YADE and
reads its own RSS: run it alone, in its own process.
"""
from __future__ import annotations

import sys

from rve_sampling.packing import PackingSpec, prepare_packing


def measure_rve_bytes(particles: int, k: int) -> tuple[float, float]:
    """(bytes per RVE, base RSS) of this process holding ``k`` RVEs of ``particles``: how
    RVE_BYTES_MEASURED and WORKER_BASE_BYTES were measured (loads YADE; run it alone)."""
    import gc

    import numpy as np

    from coupled.dem.rve import RVE

    packing = prepare_packing(PackingSpec(n_particles=particles, void_ratio=0.528, seed=1))

    def held_rve():
        rve = RVE(packing.path, steps_per_strain=3e5)
        rve.checkpoint()                          # the in-memory start-of-step state
        rve.apply_increment(np.eye(3) * -1e-4)    # contacts exist, as after a solve
        return rve

    first = held_rve()   # YADE booted and one scene: a worker's base
    gc.collect()
    base = _rss_bytes()
    held = [held_rve() for _ in range(k)]
    gc.collect()
    per_rve = (_rss_bytes() - base) / k
    del first, held
    return per_rve, base


def _rss_bytes() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return float(line.split()[1]) * 1024
    raise OSError("no VmRSS in /proc/self/status")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    n, count = (int(argv[0]) if argv else 300), (int(argv[1]) if len(argv) > 1 else 40)
    b, base = measure_rve_bytes(n, count)
    print(f"{n} particles: {b:.0f} bytes per RVE, base RSS {base:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
