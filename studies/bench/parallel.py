"""Parallel efficiency of the RVE pool: the same run on 1 and 2 local workers and on MPI with
2 RVE ranks (issue 14, item 5).

    .venv/bin/python -m studies.bench parallel [--scene studies/scenes/default.toml]
        [--steps 3] [--cycles 2] [--out runs/bench_parallel] [--json F] [--nice 19]

Each variant is one ``femxdem run`` of the scene's first ``--steps`` load steps with
``rve.update = "restore"`` (the scene's restore kind: fork snapshots by default), started as
a subprocess (MPI: ``mpirun --allow-run-as-root --oversubscribe -n 3``, rank 0 the FEM),
the variants in turn ``--cycles`` times, so that drifts of the shared machine's load hit
all of them; runs that exist (a completed summary.json) are kept: the study resumes.

Printed: per run the loop wall time (summary.json ``loop_seconds``), DEM solves, the share
outside DEM stepping, µs per DEM step on the critical path (how fast the DEM stepped
during that run: the contention gauge), the CPU seconds of the whole process tree and the
load average before and after; then medians and the efficiencies
E_N = T_1 / (N · T_N) from the median loop times, and the same with every run's
critical-path DEM stepping rescaled to the 1-worker runs' µs per DEM step (on a shared
machine the runs with more processes get less of each core: this separates what the code
loses from what the machine's other load takes), whether every run gave the same results
(results.nc ``axial_stress`` and the last ``field_stress``, bit for bit), and the load
balance of the 2-worker runs from their rve_log.h5: per round, the mean over the workers of
their DEM steps (deterministic) and solve seconds over the busiest one's, and whether the
Gauss points got different numbers of solves per step (in restore mode every point is
solved once per Newton round, so they cannot).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

SCENES = Path(__file__).parents[1] / "scenes"   # studies/scenes
EXE = str(Path(sys.executable).with_name("femxdem"))
MPIRUN = ["mpirun", "--allow-run-as-root", "--oversubscribe"]
VARIANTS = (("local, 1 worker", 1, {"parallel.backend": "local", "parallel.workers": 1}),
            ("local, 2 workers", 2, {"parallel.backend": "local", "parallel.workers": 2}),
            ("mpi, 2 RVE ranks", 2, {"parallel.backend": "mpi"}))


def overrides(scene_path: str, steps: int) -> dict:
    from coupled.scene import load_scene
    from studies.ensemble import first_steps
    return {**first_steps(load_scene(scene_path), steps), "rve.update": "restore"}


def _set_args(over: dict) -> list[str]:
    out = []
    for k, v in over.items():
        text = json.dumps(v) if not isinstance(v, str) else v
        out += ["--set", f"{k}={text.lower() if isinstance(v, bool) else text}"]
    return out


def run_variant(scene_path, folder: Path, over: dict, mpi_ranks: int = 0, nice: int = 19,
                log=print) -> dict:
    """One ``femxdem run`` into ``folder`` (kept when it completed before); its summary and
    what the run cost the machine (CPU seconds of the process tree, load averages)."""
    meta = folder / "bench_parallel.json"
    if (folder / "summary.json").exists() and meta.exists():
        s = json.loads((folder / "summary.json").read_text())
        if s.get("completed"):
            return {**s, **json.loads(meta.read_text())}
    folder.parent.mkdir(parents=True, exist_ok=True)
    cmd = [EXE, "run", str(scene_path), "--out", str(folder), "--overwrite", *_set_args(over)]
    if mpi_ranks:
        cmd = [*MPIRUN, "-n", str(mpi_ranks), *cmd]
    if nice:
        cmd = ["nice", "-n", str(nice), *cmd]
    log("   " + " ".join(cmd))
    load0, cpu0, t0 = os.getloadavg()[0], _children_cpu(), time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{r.stdout[-2000:]}{r.stderr[-2000:]}")
    extra = dict(command=cmd, process_seconds=time.perf_counter() - t0,
                 cpu_seconds=_children_cpu() - cpu0, load_before=load0,
                 load_after=os.getloadavg()[0])
    meta.write_text(json.dumps(extra, indent=1))
    return {**json.loads((folder / "summary.json").read_text()), **extra}


def _children_cpu() -> float:
    u = resource.getrusage(resource.RUSAGE_CHILDREN)
    return u.ru_utime + u.ru_stime


def us_per_dem_step(s: dict) -> float:
    """The critical path's DEM stepping per DEM step of one worker, µs."""
    per_worker = s["dem_steps"] / max(1, s["workers"])
    return 1e6 * s["loop_dem_stepping"] / max(1.0, per_worker)


def same_results(folders) -> bool:
    """Bit-identical axial stress and last Gauss-point stress field in every run."""
    import xarray as xr
    got = []
    for f in folders:
        with xr.open_dataset(Path(f) / "results.nc", engine="h5netcdf") as ds:
            got.append((ds["axial_stress"].values.copy(), ds["field_stress"].values[-1].copy()))
    return all(np.array_equal(a[0], got[0][0]) and np.array_equal(a[1], got[0][1])
               for a in got[1:])


def balance(folder) -> dict:
    """Load balance over the workers from a run's rve_log.h5 (module docstring)."""
    from data_schema import read_records
    rec = read_records(Path(folder) / "rve_log.h5",
                       ["step", "iteration", "gauss_point", "worker", "dem_steps", "seconds"])
    step, it, worker = rec["step"], rec["iteration"], rec["worker"]
    # a round: a run of consecutive rows with the same (step, iteration)
    new = np.r_[True, (step[1:] != step[:-1]) | (it[1:] != it[:-1])]
    rnd = np.cumsum(new) - 1
    workers = np.unique(worker)
    out = {"rounds": int(rnd[-1] + 1), "workers": int(workers.size)}
    for key in ("dem_steps", "seconds"):
        out[f"{key}_balance"] = _balance(rnd, np.searchsorted(workers, worker), rec[key])
    # the same solves in k contiguous blocks of Gauss points (the pool's sharding until it
    # dealt points in turn), as if
    # there were k workers: how balance goes as the blocks shrink
    gp = rec["gauss_point"]
    n = int(gp.max()) + 1
    ks = [k for k in (2, 4, 8, 16, n) if k <= n]
    out["points"] = n
    out["dem_steps_balance_if"] = {
        k: _balance(rnd, np.minimum(gp * k // n, k - 1), rec["dem_steps"]) for k in ks}
    # ... and dealt out in turn (point g to worker g mod k), which mixes the regions
    out["dem_steps_balance_if_interleaved"] = {
        k: _balance(rnd, gp % k, rec["dem_steps"]) for k in ks}
    # solves per Gauss point and step: equal for all points?
    counts = {}
    for s, g in zip(step, rec["gauss_point"]):
        counts[(int(s), int(g))] = counts.get((int(s), int(g)), 0) + 1
    per_step = {}
    for (s, _), c in counts.items():
        per_step.setdefault(s, set()).add(c)
    out["solves_per_point_differ"] = any(len(v) > 1 for v in per_step.values())
    spp = rec["dem_steps"].astype(float)
    out["dem_steps_per_solve"] = dict(mean=float(spp.mean()), min=float(spp.min()),
                                      max=float(spp.max()),
                                      cv=float(spp.std() / spp.mean()))
    return out


def _balance(rnd, shard, cost) -> float:
    """Σ over rounds of the shards' mean cost / Σ over rounds of the busiest shard's."""
    per = np.zeros((rnd[-1] + 1, int(shard.max()) + 1))
    np.add.at(per, (rnd, shard), np.asarray(cost, float))
    return float(per.sum() / (per.shape[1] * per.max(axis=1).sum()))


def measure(scene_path, steps: int, cycles: int, out: Path, nice: int = 19, log=print) -> dict:
    over = overrides(scene_path, steps)
    rows = []
    for cycle in range(cycles):
        for name, n, extra in VARIANTS:
            folder = out / f"{name.split(',')[0]}-{n}-{cycle}"
            log(f"== {name} (cycle {cycle + 1}/{cycles})")
            s = run_variant(scene_path, folder, {**over, **extra},
                            mpi_ranks=n + 1 if extra["parallel.backend"] == "mpi" else 0,
                            nice=nice, log=log)
            rows.append(dict(variant=name, n=n, cycle=cycle, folder=str(folder),
                             loop=s["loop_seconds"], stepping=s["loop_dem_stepping"],
                             solves=s["dem_solves"],
                             dem_steps=s["dem_steps"], rounds=s["trials_total"],
                             outside=s["outside_dem_stepping_share"],
                             us_step=us_per_dem_step(s), cpu=s["cpu_seconds"],
                             load=(s["load_before"], s["load_after"])))
            log(f"   loop {s['loop_seconds']:.1f} s, {us_per_dem_step(s):.0f} µs per DEM step")
    # the same DEM speed for every run: its critical-path stepping rescaled to the median
    # µs per DEM step of the 1-worker runs (the rest of the loop kept as measured)
    ref = statistics.median(r["us_step"] for r in rows if r["n"] == 1
                            and r["variant"] == VARIANTS[0][0])
    for r in rows:
        r["loop_same_speed"] = r["loop"] - r["stepping"] * (1 - ref / r["us_step"])
    med, eff, med_s, eff_s = {}, {}, {}, {}
    for name, n, _ in VARIANTS:
        med[name] = statistics.median(r["loop"] for r in rows if r["variant"] == name)
        med_s[name] = statistics.median(r["loop_same_speed"] for r in rows
                                        if r["variant"] == name)
    for name, n, _ in VARIANTS:
        eff[name] = med[VARIANTS[0][0]] / (n * med[name])
        eff_s[name] = med_s[VARIANTS[0][0]] / (n * med_s[name])
    two = [r["folder"] for r in rows if r["variant"] == VARIANTS[1][0]]
    return dict(scene=str(scene_path), steps=steps, cycles=cycles, rows=rows,
                median_loop=med, efficiency=eff, reference_us_per_dem_step=ref,
                median_loop_same_speed=med_s, efficiency_same_speed=eff_s,
                identical=same_results([r["folder"] for r in rows]),
                balance=balance(two[0]))


def print_report(res: dict) -> None:
    print(f"\nscene {res['scene']}, first {res['steps']} load steps, rve.update = restore, "
          f"{res['cycles']} cycle(s) of the variants in turn\n")
    print("| variant | cycle | loop s | DEM solves | rounds | outside DEM stepping | "
          "µs / DEM step | loop s at the 1-worker DEM speed | CPU s (process tree) | "
          "load before / after |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in res["rows"]:
        print(f"| {r['variant']} | {r['cycle'] + 1} | {r['loop']:.1f} | {r['solves']} | "
              f"{r['rounds']} | {100 * r['outside']:.1f} % | {r['us_step']:.0f} | "
              f"{r['loop_same_speed']:.1f} | {r['cpu']:.0f} | "
              f"{r['load'][0]:.2f} / {r['load'][1]:.2f} |")
    print(f"\n| variant | median loop s | efficiency T1 / (N T_N) | median loop s at "
          f"{res['reference_us_per_dem_step']:.0f} µs per DEM step | efficiency at that speed |")
    print("|---|---|---|---|---|")
    for name, t in res["median_loop"].items():
        print(f"| {name} | {t:.1f} | {100 * res['efficiency'][name]:.1f} % | "
              f"{res['median_loop_same_speed'][name]:.1f} | "
              f"{100 * res['efficiency_same_speed'][name]:.1f} % |")
    b = res["balance"]
    d = b["dem_steps_per_solve"]
    print(f"\nresults identical in every run (axial_stress, last field_stress): "
          f"{'yes' if res['identical'] else 'NO'}")
    print(f"load balance of the 2-worker run ({b['rounds']} rounds): DEM steps "
          f"{100 * b['dem_steps_balance']:.1f} %, solve seconds {100 * b['seconds_balance']:.1f} % "
          f"(mean worker / busiest worker); DEM steps per solve {d['min']:.0f}–{d['max']:.0f} "
          f"(mean {d['mean']:.0f}, CV {100 * d['cv']:.1f} %); solves per Gauss point and step "
          f"{'DIFFER' if b['solves_per_point_differ'] else 'equal for every point'}")
    print("\nthe same solves on k workers, DEM-steps balance (mean worker / busiest worker):\n")
    print("| k | points per worker | contiguous blocks | dealt out in turn (the pool's sharding) |")
    print("|---|---|---|---|")
    for k, v in b["dem_steps_balance_if"].items():
        print(f"| {k} | {b['points'] / int(k):.1f} | {100 * v:.1f} % | "
              f"{100 * b['dem_steps_balance_if_interleaved'][k]:.1f} % |")


def balance_at(res: dict, points_per_worker: float) -> float:
    """The contiguous-block DEM-steps balance at ``points_per_worker`` Gauss points per
    worker, interpolated (log points) in a measurement's k-block table, relative to its
    2-worker value (which the measured efficiency already holds); clamped at its ends."""
    b = res["balance"]
    pts = np.array([b["points"] / int(k) for k in b["dem_steps_balance_if"]])
    val = np.array(list(b["dem_steps_balance_if"].values()))
    order = np.argsort(pts)
    x = np.interp(np.log(max(points_per_worker, 1e-9)), np.log(pts[order]), val[order])
    return float(x / val[np.argmax(pts)])


def efficiency_of(out) -> dict | None:
    """The efficiencies of a finished measurement (its JSON in ``out``), None without one."""
    path = Path(out) / "bench_parallel.json"
    return json.loads(path.read_text()) if path.exists() else None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=str(SCENES / "default.toml"))
    ap.add_argument("--steps", type=int, default=3, help="first N load steps")
    ap.add_argument("--cycles", type=int, default=2, help="the variants in turn, N times")
    ap.add_argument("--out", default="runs/bench_parallel")
    ap.add_argument("--nice", type=int, default=19, help="niceness of the runs (0: none)")
    ap.add_argument("--json", help="write the result as JSON here too")
    a = ap.parse_args(argv)
    if shutil.which("mpirun") is None:
        ap.error("mpirun not found (apt-get install openmpi-bin)")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    res = measure(a.scene, a.steps, a.cycles, out, nice=a.nice,
                  log=lambda m: print(m, flush=True))
    (out / "bench_parallel.json").write_text(json.dumps(res, indent=1))
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1))
    print_report(res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
