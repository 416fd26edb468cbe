"""Packing preparation over seeds: which seeds reach e₀, by which method, at what cost.

    .venv/bin/python -m studies.packing_sweep --particles 300 1000 --seeds 1-10 \
        [--void-ratio 0.528] [--out runs/packing_sweep] [--cache DIR]

For every (particles, seed) it prepares the packing of the default spec (radii 2–6 mm, p₀ =
100 kPa, Table 1 contact model) at e₀ with ``prepare_packing`` and records the method used
(``friction``: friction control alone; ``densified``: then frictionless strain cycles;
``unreachable``: neither), e and p reached, the unbalanced force, the seconds and DEM steps of
the whole preparation (the failed first try included) and, for densified packings, what the
first try reached and how many cycles it took. It prints the table and writes it as
``packing_sweep.json`` and ``packing_sweep.md`` in ``--out`` after every packing (so a long
sweep can be read while it runs; a rerun takes what is cached and says so).

The cache is ``--out``/cache unless ``--cache`` is given, so that the times are those of a
preparation, not of a cache hit (a cached packing reports the cost stored when it was made).
One core (OMP_NUM_THREADS=1); the machine may be shared, so the DEM steps are the cost to
compare, the seconds are indicative.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from rve_sampling.packing import PackingSpec, UnreachableTarget, prepare_packing  # noqa: E402

COLUMNS = ("particles", "seed", "method", "e", "p_kPa", "unbalanced", "seconds", "dem_steps",
           "first_try_e", "cycles", "densify_steps")


def parse_seeds(text: str) -> list[int]:
    """``1-10``, ``1,3,7`` or a mix (``1-3,7``)."""
    out: list[int] = []
    for part in text.split(","):
        a, sep, b = part.partition("-")
        out.extend(range(int(a), int(b) + 1) if sep else [int(a)])
    return out


def sweep_one(n: int, seed: int, void_ratio: float, cache: Path, log) -> dict:
    spec = PackingSpec(n_particles=n, void_ratio=void_ratio, seed=seed)
    row = dict(particles=n, seed=seed, target=void_ratio, tol=spec.void_ratio_tol)
    t0 = time.perf_counter()
    try:
        p = prepare_packing(spec, cache, log=log)
    except UnreachableTarget as exc:
        row.update(method="unreachable", error=str(exc), seconds=time.perf_counter() - t0)
        return row
    m = p.metadata()
    first = m.get("first_try", {})
    dens = m.get("densification", {})
    row.update(method=p.method, e=p.void_ratio, p_kPa=p.pressure / 1e3,
               unbalanced=p.unbalanced_force, seconds=p.seconds, dem_steps=p.dem_steps,
               from_cache=p.from_cache, packing_id=p.id,
               first_try_e=min(first["void_ratios"]) if first else p.void_ratio,
               cycles=dens.get("cycles", 0), densify_steps=dens.get("dem_steps", 0),
               densify_seconds=dens.get("seconds", 0.0))
    return row


def _fmt(row: dict, col: str) -> str:
    v = row.get(col)
    if v is None:
        return "–"
    if col in ("e", "first_try_e"):
        return f"{v:.4f}"
    if col == "p_kPa":
        return f"{v:.1f}"
    if col == "unbalanced":
        return f"{v:.4f}"
    if col == "seconds":
        return f"{v:.0f}"
    if col in ("dem_steps", "densify_steps"):
        return f"{v:,}"
    return str(v)


def markdown(rows: list[dict]) -> str:
    head = ("| particles | seed | method | e reached | p (kPa) | unbalanced | seconds | DEM steps "
            "| first try: lowest e | cycles | cycling DEM steps |")
    lines = [head, "|" + "---|" * len(COLUMNS)]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r, c) for c in COLUMNS) + " |")
    lines.append("")
    for n in sorted({r["particles"] for r in rows}):
        rs = [r for r in rows if r["particles"] == n]
        ok = [r for r in rs if r["method"] != "unreachable"]
        dens = [r for r in rs if r["method"] == "densified"]
        line = (f"- {n} particles: {len(ok)} of {len(rs)} seeds reach e₀ ± tol "
                f"({len(ok) - len(dens)} by friction control, {len(dens)} densified)")
        if ok:
            line += (f"; mean cost {sum(r['seconds'] for r in ok) / len(ok):.0f} s, "
                     f"{sum(r['dem_steps'] for r in ok) / len(ok):,.0f} DEM steps per packing")
        lines.append(line)
    for r in rows:
        if r["method"] == "unreachable":
            lines.append(f"- {r['particles']} particles, seed {r['seed']}: {r['error']}")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--particles", type=int, nargs="+", default=[300])
    ap.add_argument("--seeds", default="1-10", help="e.g. 1-10 or 1,3,7")
    ap.add_argument("--void-ratio", type=float, default=0.528, help="target e0")
    ap.add_argument("--out", default="runs/packing_sweep", help="folder of the json/md table")
    ap.add_argument("--cache", help="packing cache (default OUT/cache)")
    ap.add_argument("--quiet", action="store_true", help="no consolidation progress lines")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(args.cache) if args.cache else out / "cache"
    log = None if args.quiet else (lambda msg: print("   ", msg, flush=True))
    rows: list[dict] = []
    for n in args.particles:
        for seed in parse_seeds(args.seeds):
            print(f"== {n} particles, seed {seed}", flush=True)
            row = sweep_one(n, seed, args.void_ratio, cache, log)
            rows.append(row)
            print("   -> " + ", ".join(f"{c}={_fmt(row, c)}" for c in COLUMNS[2:]), flush=True)
            (out / "packing_sweep.json").write_text(json.dumps(rows, indent=1))
            (out / "packing_sweep.md").write_text(markdown(rows))
    print()
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
