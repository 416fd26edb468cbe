"""The paper's scale, projected from measurements on this machine (issue 14, item 4).

    .venv/bin/python -m studies.bench projection [--out runs/projection] [--cycles 3]
        [--cores 80 256 1024] [--round-factor 0.65] [--efficiency-from runs/bench_parallel]
        [--json F] [--figure F.png]

1. **The slice**: a paper cube scene (``--scene``, studies/scenes/paper/cube_ctc.toml) at one
   element (8 RVEs of its 1000 particles), the paper's 1e5 DEM steps per unit strain and
   0.1 % axial strain per step, rve.update = restore (fork restores), its first
   ``--steps`` (3) load steps on ``--workers`` (2) local workers, ``--cycles`` times
   (``femxdem run`` subprocesses, kept when they exist: the study resumes). From each
   summary.json: RVE solves, DEM steps, Newton rounds per step (failed attempts included),
   c = core-seconds per RVE solve (the loop's wall time × workers / solves: everything a
   worker core spends per solve, restores and messages included), the share of the loop
   outside DEM stepping, and µs per DEM step on the critical path. The machine is shared:
   c is also given at the idle DEM speed (scaled by 547 µs per 1000-particle DEM step,
   studies/bench/rve.py, over the µs measured).
2. **The master's serial work at the paper's mesh** (1024 twenty-node elements, 8192 Gauss
   points, ~14,000 free DOFs; CPU seconds of one thread, as a cluster rank has it: the
   machine is shared), with the Newton matrix assembled from the slice's own RVE
   tangents (each of the 8192 points draws one of the slice's 8, seeded): one iteration's
   assembly; the linear solve by SuperLU (what the solver does today at this size),
   Jacobi-BiCGSTAB, and over the slice's Newton sequences ``lu-reuse`` and, with pyamg,
   ``amg`` (coupled/fem/linear.py: the attempt's first factorization or AMG hierarchy
   preconditions GMRES at its later iterations); unpickling and stacking the replies of
   8192 solves; the solve log of a round of 8192 solves.
3. **The projection** for each of the eight paper scenes (studies/scenes/paper/*.toml,
   through coupled.scene.load_scene; 8 Gauss points per element): RVE solves = RVEs ×
   load steps × rounds per step; DEM core-hours = solves × c / 3600 (the count of the
   issue's earlier ≈ 210); on N cores (one MPI rank the master, N − 1 RVE ranks) a round
   takes ⌈RVEs / (N − 1)⌉ · c / E + t_master, with E the parallel efficiency measured by
   studies/bench/parallel.py (``--efficiency-from``: its MPI run at the 1-worker runs' DEM
   speed, since a cluster gives every rank its own core; 1 without one) and
   t_master the master's serial work per round (part 2); wall hours = load steps × rounds
   per step × round; billed core-hours = N × wall hours. E on N cores is the measured one
   times the load balance of contiguous blocks of RVEs / (N − 1) points that the same
   measurement gives (relative to its own 2-worker balance). The master takes half a round
   from the smallest N where t_master is at least the RVE ranks' part. Rounds per step: the slice's,
   ``--round-factor`` times them (a faster Newton solver or a warm start), and those of the
   bench_parallel runs (the default scene, 6 elements).

Printed as markdown tables; ``--json`` writes every number, ``--figure`` a PNG of the wall
hours and the master's share against the core count.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from pathlib import Path

# the master's work on one core, as on a cluster rank (before numpy loads its BLAS)
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from coupled.resources import DEM_STEPS_PER_SECOND_MEASURED  # noqa: E402
from studies.bench.fem import timed_median  # noqa: E402
from studies.bench.parallel import (balance_at, efficiency_of, run_variant,  # noqa: E402
                                    us_per_dem_step)

CPU = time.process_time    # the master's timings: CPU seconds (the machine is shared)

PAPER = Path(__file__).parents[1] / "scenes" / "paper"   # studies/scenes/paper
GAUSS_PER_ELEMENT = 8
AUTHORS_CORE_HOURS = 1900.0        # ~24 h on 80 cores per scene (Guo & Zhao 2016)
EARLIER_CORE_HOURS = 210.0         # the earlier slice: 0.162 core-s/solve, 5.7 rounds
TARGET = 0.6                       # the target: <= 0.6 x the earlier projection
# µs per DEM step of a 1000-particle RVE on an idle core (studies/bench/rve.py, docs/dem.md)
IDLE_US_PER_STEP = 1e6 / dict(DEM_STEPS_PER_SECOND_MEASURED)[1000]


# ----------------------------------------------------------------------------- 1. slice
def slice_overrides(scene_path, steps: int, workers: int) -> dict:
    from coupled.scene import load_scene
    from studies.ensemble import first_steps
    base = load_scene(scene_path)
    return {**first_steps(base, steps), "specimen.elements": [1, 1, 1],
            "rve.update": "restore", "rve.restore": "fork", "rve.steps_per_strain": 1e5,
            "parallel.backend": "local", "parallel.workers": workers}


def run_slice(scene_path, steps, workers, cycles, out: Path, nice=19, log=print) -> dict:
    over = slice_overrides(scene_path, steps, workers)
    runs = []
    for k in range(cycles):
        folder = out / f"slice-{k}"
        log(f"== slice {k + 1}/{cycles}: {Path(scene_path).name}, 1 element, {steps} steps, "
            f"{workers} local worker(s)")
        runs.append(slice_numbers(run_variant(scene_path, folder, over, nice=nice, log=log),
                                  folder))
    keys = [k for k, v in runs[0].items() if isinstance(v, (int, float))]
    med = {k: statistics.median(r[k] for r in runs) for k in keys}
    return dict(scene=str(scene_path), steps=steps, workers=workers, runs=runs, median=med)


def slice_numbers(s: dict, folder: Path) -> dict:
    from studies.ensemble import run_cost
    c = run_cost(folder)
    n, w, tb = s["dem_solves"], s["workers"], s["time_breakdown"]
    return dict(folder=str(folder), solves=n, dem_steps=s["dem_steps"], rounds=c["rounds"],
                rounds_per_step=c["rounds_per_step"], cut_steps=c["cut_steps"],
                dem_steps_per_solve=s["dem_steps"] / n,
                core_s=s["loop_seconds"] * w / n,
                core_s_idle=s["loop_seconds"] * w / n * IDLE_US_PER_STEP / us_per_dem_step(s),
                outside=s["outside_dem_stepping_share"],
                log_s_per_solve=tb["logging"] / n,
                us_per_dem_step=us_per_dem_step(s), loop_seconds=s["loop_seconds"],
                load=(s["load_before"], s["load_after"]))


def slice_tangents(folder: Path) -> list[np.ndarray]:
    """The slice's Newton sequences: per attempt, its trial tangents (iterations, points,
    3,3,3,3) in order. A round is a run of consecutive rows of one (step, iteration); an
    attempt ends where the step changes or the iteration number does not rise."""
    from data_schema import read_records
    rec = read_records(Path(folder) / "rve_log.h5",
                       ["step", "iteration", "gauss_point", "tangent"])
    step, it, gp, tan = rec["step"], rec["iteration"], rec["gauss_point"], rec["tangent"]
    starts = np.flatnonzero(np.r_[True, (step[1:] != step[:-1]) | (it[1:] != it[:-1])])
    seqs, cur = [], []
    for a, b in zip(starts, [*starts[1:], len(step)]):
        if cur and (step[a] != step[a - 1] or it[a] <= it[a - 1]):
            seqs.append(np.array(cur))
            cur = []
        cur.append(tan[a:b][np.argsort(gp[a:b])])
    return [*seqs, np.array(cur)] if cur else seqs


# ------------------------------------------------------------------ 2. the master's solve
def master_solve(seqs: list[np.ndarray], repeats: int = 3, seed: int = 0, log=print) -> dict:
    from coupled.fem.linear import Reuse, solve_linear
    from studies.bench.fem import newton_system
    spec, s, _, assemble = newton_system(1024)
    asm = s.asm
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, seqs[0].shape[1], spec.n_elements * GAUSS_PER_ELEMENT)
    du = 1e-6 * rng.standard_normal((spec.n_nodes, 3))
    tangent = seqs[0][0][pick]
    t_asm, (K, f, _) = timed_median(lambda: assemble(du, tangent), repeats, CPU)
    rhs = f[asm.free_dofs] + 1e-3 * np.abs(f).max() * rng.standard_normal(asm.n_free)
    out = dict(elements=spec.n_elements, gauss=spec.n_elements * GAUSS_PER_ELEMENT,
               free_dofs=int(asm.n_free), nnz=int(asm.nnz), assembly=t_asm, solve={},
               reuse={},
               replies=replies_seconds(spec.n_elements * GAUSS_PER_ELEMENT, repeats),
               logging=logging_seconds(spec.n_elements * GAUSS_PER_ELEMENT, 6))
    ref = solve_linear(K, rhs, "splu")

    def timed(name, kind, n, **kw):
        t, x = timed_median(lambda: solve_linear(K, rhs, kind, 1e-10, **kw), n, CPU)
        out["solve"][name] = dict(seconds=t, error=float(np.linalg.norm(x - ref)
                                                         / np.linalg.norm(ref)))
        log(f"   {name}: {t:.3f} s")

    timed("splu", "splu", repeats)
    timed("bicgstab (Jacobi)", "bicgstab", 1)
    kinds = ["lu-reuse"]
    try:
        import pyamg  # noqa: F401  (only whether it is installed)
        kinds.append("amg")
    except ImportError:
        log("   pyamg not installed: no AMG rows")
    Ks = [[assemble(du, t[pick])[0] for t in seq] for seq in seqs]
    for kind in kinds:
        out["reuse"][kind] = reuse_sequences(Ks, rhs, kind, Reuse(coordinates=s.x,
                                                                   free_dofs=asm.free_dofs))
        r = out["reuse"][kind]
        log(f"   {kind}: first {r['first']:.3f} s, later {r['later'] or 0:.3f} s "
            f"({r['later_calls']} calls, median {r['gmres_iterations']} GMRES iterations, "
            f"{r['refactorizations']} rebuilt)")
    return out


def reuse_sequences(Ks, rhs, kind: str, reuse) -> dict:
    """``kind`` (lu-reuse, amg) over Newton sequences of matrices: the first call of each
    attempt builds the preconditioner (reset), the later ones reuse it."""
    from coupled.fem.linear import solve_linear
    first, later, its, rebuilt = [], [], [], 0
    for seq in Ks:
        reuse.reset()
        for k, K in enumerate(seq):
            before = (reuse.factorizations, reuse.krylov_iterations)
            t0 = CPU()
            solve_linear(K, rhs, kind, 1e-10, reuse=reuse)
            (first if k == 0 else later).append(CPU() - t0)
            if k:
                its.append(reuse.krylov_iterations - before[1])
                rebuilt += reuse.factorizations - before[0]
    return dict(first=statistics.median(first),
                later=statistics.median(later) if later else None,
                gmres_iterations=statistics.median(its) if its else None,
                later_calls=len(later), refactorizations=rebuilt, attempts=len(Ks))


def replies_seconds(n: int, repeats: int = 3) -> float:
    """What the master does with the replies of a round of ``n`` solves: unpickle them (what
    the MPI receive or the pipe does) and stack stress and tangent for the FEM, seconds."""
    import pickle
    from coupled.constitutive import TrialResult
    rng = np.random.default_rng(1)
    msg = pickle.dumps({g: TrialResult(rng.standard_normal((3, 3)),
                                       rng.standard_normal((3, 3, 3, 3)), 150, 0.07, 0.06, 1,
                                       restored=True) for g in range(n)})

    def merge():
        res = pickle.loads(msg)
        return (np.stack([r.stress for r in res.values()]),
                np.stack([r.tangent for r in res.values()]))

    return timed_median(merge, repeats, CPU)[0]


def logging_seconds(n: int, rounds: int, diagnostics=("void_ratio", "mean_rotation",
                                                     "fabric_anisotropy")) -> float:
    """The solve log's CPU seconds per round of ``n`` solves (a step of ``rounds`` rounds and
    its commit, written to a scratch rve_log.h5), as the master pays them."""
    import tempfile
    from coupled.constitutive import Response, TrialResult
    from coupled.log_hook import SolveLog
    from coupled.observers import CommitEvent, TrialEvent
    from coupled.fem.materials import isotropic_tensor
    rng = np.random.default_rng(2)
    stress = -1e5 * np.eye(3) + 1e3 * rng.standard_normal((n, 3, 3))
    tangent = np.broadcast_to(isotropic_tensor(2e7, 3e7), (n, 3, 3, 3, 3)).copy()
    solves = {g: TrialResult(stress[g], tangent[g], 150, 0.07, 0.06, 1, restored=True)
              for g in range(n)}
    shapes = {"mean_rotation": (3,), "fabric": (3, 3)}
    with tempfile.TemporaryDirectory() as tmp:
        log = SolveLog(Path(tmp) / "rve_log.h5", "projection", [f"p{g % 8}" for g in range(n)],
                       diagnostics=diagnostics)
        t0 = CPU()
        for it in range(rounds):
            log.on_trial(TrialEvent(1, it, 1e-3 * stress, Response(stress, tangent, solves),
                                    stress, tangent, rng.standard_normal((n, 3))))
        log.on_commit(CommitEvent(1, {d: rng.standard_normal((n, *shapes.get(d, ())))
                                      for d in diagnostics}))
        seconds = CPU() - t0
        log.close()
        return seconds / rounds


def master_seconds(m: dict, rounds_per_step: float) -> dict:
    """The master's serial seconds per round: assembly + the solve + the replies (unpickle,
    stack) and the solve log of a round; lu-reuse averaged over a step's rounds (one
    factorization per attempt, the step's other rounds reuse it)."""
    extra = m["assembly"] + m["replies"] + m["logging"]
    lu = m["reuse"]["lu-reuse"]
    r = max(1.0, rounds_per_step)
    reuse = (lu["first"] + (r - 1) * (lu["later"] or lu["first"])) / r
    return {"splu (today)": extra + m["solve"]["splu"]["seconds"],
            "bicgstab (Jacobi)": extra + m["solve"]["bicgstab (Jacobi)"]["seconds"],
            "lu-reuse": extra + reuse}


# -------------------------------------------------------------------- 3. the projection
def paper_scenes(folder=PAPER) -> list[dict]:
    from coupled.resources import element_count
    from coupled.scene import load_scene
    out = []
    for p in sorted(Path(folder).glob("*.toml")):
        sc = load_scene(p)
        n_el = element_count(sc.specimen.shape, sc.specimen.elements)
        out.append(dict(name=p.stem, elements=n_el, rves=n_el * GAUSS_PER_ELEMENT,
                        steps=sc.load_steps, particles=sc.rve.particles))
    return out


def project(scene: dict, rounds_per_step: float, c: float, efficiency: float,
            t_master: float, cores, balance=None) -> dict:
    """Core-hours and wall hours of one scene (module docstring, part 3); ``balance``:
    points per rank -> the load balance relative to the measured efficiency's."""
    rounds = scene["steps"] * rounds_per_step
    solves = scene["rves"] * rounds

    def at(n):
        e = efficiency * (balance(scene["rves"] / (n - 1)) if balance else 1.0)
        dem = math.ceil(scene["rves"] / (n - 1)) * c / e
        wall = rounds * (dem + t_master) / 3600
        return dict(wall_hours=wall, billed_core_hours=n * wall, efficiency=e,
                    master_share=t_master / (dem + t_master))

    grid = np.unique(np.geomspace(2, 1 << 17, 800).astype(int))
    half = next((int(n) for n in grid if at(n)["master_share"] >= 0.5), math.inf)
    return dict(**scene, rounds_per_step=rounds_per_step, solves=solves,
                dem_core_hours=solves * c / 3600, master_dominates_from=half,
                cores={n: at(n) for n in cores})


def projection(sl: dict, m: dict, eff: float, cores, factor: float,
               more_rounds: dict | None = None, balance=None) -> dict:
    """Every scene under every variant: c measured or at idle DEM speed; the slice's rounds
    per step, ``factor`` of them, or those of ``more_rounds`` ({label: rounds per step});
    the master's solve SuperLU (today), Jacobi-BiCGSTAB or lu-reuse."""
    med = sl["median"]
    rounds = {"today's rounds": med["rounds_per_step"],
              f"rounds x {factor:g}": factor * med["rounds_per_step"], **(more_rounds or {})}
    rows = []
    for speed, c in (("measured", med["core_s"]), ("idle DEM speed", med["core_s_idle"])):
        for label, r in rounds.items():
            for solver, t_master in master_seconds(m, r).items():
                for sc in paper_scenes():
                    rows.append(dict(c_kind=speed, c=c, rounds=label, solver=solver,
                                     t_master=t_master,
                                     **project(sc, r, c, eff, t_master, cores, balance)))
    return dict(master_seconds=master_seconds(m, med["rounds_per_step"]), rows=rows,
                efficiency=eff, cores=list(cores))


# ----------------------------------------------------------------------------- report
def _select(rows, **kw):
    return [r for r in rows if all(r[k] == v for k, v in kw.items())]


def print_report(res: dict) -> None:
    sl, m, pr = res["slice"], res["master"], res["projection"]
    med = sl["median"]
    print(f"\n### 1. The slice ({Path(sl['scene']).name}, 1 element = 8 RVEs of 1000 "
          f"particles, 1e5 DEM steps per unit strain, 0.1 % per step, restore (fork), "
          f"{sl['steps']} steps, {sl['workers']} local workers)\n")
    print("| run | RVE solves | DEM steps / solve | rounds / step | cut steps | loop s | "
          "core-s / solve (loop × workers / solves) | outside DEM stepping | "
          "µs / DEM step (idle: {:.0f}) | core-s / solve at idle DEM speed | logging ms / solve "
          "| load before / after |".format(IDLE_US_PER_STEP))
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for k, r in enumerate([*sl["runs"], med]):
        name = f"{k + 1}" if k < len(sl["runs"]) else "median"
        load = f"{r['load'][0]:.1f} / {r['load'][1]:.1f}" if "load" in r else "–"
        print(f"| {name} | {r['solves']:.0f} | {r['dem_steps_per_solve']:.0f} | "
              f"{r['rounds_per_step']:.2f} | {r['cut_steps']:.0f} | {r['loop_seconds']:.1f} | "
              f"{r['core_s']:.4f} | {100 * r['outside']:.1f} % | {r['us_per_dem_step']:.0f} | "
              f"{r['core_s_idle']:.4f} | {1e3 * r['log_s_per_solve']:.2f} | {load} |")
    print(f"\n### 2. The master's serial work per Newton round at 1024 elements "
          f"({m['gauss']} Gauss points, {m['free_dofs']} free DOFs, nnz(K) {m['nnz']:,}; "
          f"K from the slice's RVE tangents)\n")
    print("| piece | CPU seconds (one thread) | rel. error vs SuperLU |")
    print("|---|---|---|")
    print(f"| assembly (geometry, ∇Δu, f_int, pressure, K) | {m['assembly']:.3f} | – |")
    for name, v in m["solve"].items():
        print(f"| solve: {name} | {v['seconds']:.3f} | {v['error']:.1e} |")
    for kind, lu in m["reuse"].items():
        what = "factorization" if kind == "lu-reuse" else "hierarchy"
        print(f"| solve: {kind}, first of an attempt ({what} built) | {lu['first']:.3f} | "
              f"{'0' if kind == 'lu-reuse' else '≤ 1e-10 (rtol)'} |")
        if lu["later"] is not None:
            print(f"| solve: {kind}, later iterations of an attempt (GMRES, median "
                  f"{lu['gmres_iterations']:.0f} iterations; {lu['refactorizations']} of "
                  f"{lu['later_calls']} rebuilt) | {lu['later']:.3f} | ≤ 1e-10 (rtol) |")
    print(f"| the replies of {m['gauss']} solves (unpickle, stack) | {m['replies']:.3f} | – |")
    print(f"| the solve log of a round of {m['gauss']} solves (a step of 6 rounds and its "
          f"commit) | {m['logging']:.3f} | – |")
    for name, t in pr["master_seconds"].items():
        how = (f" ({med['rounds_per_step']:.2f} rounds per step, one factorization each)"
               if name == "lu-reuse" else "")
        print(f"| **per round, master solve {name}**{how} | **{t:.2f}** | |")
    cores = pr["cores"]
    print(f"\n### 3. The eight paper scenes: today's rounds ({med['rounds_per_step']:.2f} per "
          f"step), master solve splu (today), E = {100 * pr['efficiency']:.1f} %, "
          f"c = {med['core_s']:.4f} core-s per solve (measured)\n")
    head = " | ".join(f"N = {n}: wall h (billed core-h)" for n in cores)
    print(f"| scene | elements | RVEs | load steps | RVE solves | DEM core-h | {head} |")
    print("|" + "---|" * (6 + len(cores)))
    for r in _select(pr["rows"], c_kind="measured", rounds="today's rounds",
                     solver="splu (today)"):
        cells = " | ".join(f"{v['wall_hours']:.1f} ({v['billed_core_hours']:,.0f})"
                           for v in r["cores"].values())
        print(f"| {r['name']} | {r['elements']} | {r['rves']} | {r['steps']} | "
              f"{r['solves']:,.0f} | {r['dem_core_hours']:.0f} | {cells} |")
    effs = pr["rows"][0]["cores"]
    print("\nParallel efficiency on N cores, E × the load balance at RVEs / (N − 1) points per "
          f"rank ({pr['balance_source']}): "
          + ", ".join(f"N = {n}: {100 * v['efficiency']:.0f} %" for n, v in effs.items()))
    shapes = {(r["rves"], r["steps"]) for r in pr["rows"]}
    first = pr["rows"][0]["name"]
    which = (f"every scene ({first}'s numbers: all eight have the same RVEs and steps)"
             if len(shapes) == 1 else first)
    print(f"\nVariants, {which}:\n")
    head = " | ".join(f"N = {n}: wall h / billed core-h / master share" for n in cores)
    print(f"| c (core-s / solve) | rounds / step | master solve | master s / round | "
          f"DEM core-h | {head} | master ≥ half a round from N ≈ |")
    print("|" + "---|" * (6 + len(cores)))
    for r in _select(pr["rows"], name=first):
        cells = " | ".join(f"{v['wall_hours']:.1f} / {v['billed_core_hours']:,.0f} / "
                           f"{100 * v['master_share']:.0f} %" for v in r["cores"].values())
        print(f"| {r['c']:.4f} ({r['c_kind']}) | {r['rounds_per_step']:.2f} ({r['rounds']}) | "
              f"{r['solver']} | {r['t_master']:.2f} | {r['dem_core_hours']:.0f} | {cells} | "
              f"{r['master_dominates_from']:.0f} |")
    for t in res["target"]:
        print(f"\nDEM core-hours per paper scene, c {t['c_kind']}: {t['core_hours']:.0f} "
              f"against the earlier {EARLIER_CORE_HOURS:.0f} ({t['ratio']:.2f}x; target <= "
              f"{TARGET}x: {'MET' if t['met'] else 'NOT MET'}); with rounds x {t['factor']:g}: "
              f"{t['core_hours_factor']:.0f} ({t['ratio_factor']:.2f}x)")
    print(f"\nthe authors: ~{AUTHORS_CORE_HOURS:.0f} core-hours per scene (~24 h on 80 cores)")


def targets(pr: dict, factor: float) -> list[dict]:
    out = []
    for kind in ("measured", "idle DEM speed"):
        today = _select(pr["rows"], c_kind=kind, rounds="today's rounds", solver="splu (today)")
        faster = _select(pr["rows"], c_kind=kind, solver="splu (today)",
                         rounds=f"rounds x {factor:g}")
        ch = statistics.median(r["dem_core_hours"] for r in today)
        chf = statistics.median(r["dem_core_hours"] for r in faster)
        out.append(dict(c_kind=kind, core_hours=ch, ratio=ch / EARLIER_CORE_HOURS,
                        met=ch <= TARGET * EARLIER_CORE_HOURS, factor=factor,
                        core_hours_factor=chf, ratio_factor=chf / EARLIER_CORE_HOURS))
    return out


def figure(res: dict, path) -> None:
    from coupled.figures import figure as new_figure, save
    pr, med, m = res["projection"], res["slice"]["median"], res["master"]
    scene = next(s for s in paper_scenes() if s["name"] == "cube_ctc")
    eff = pr["efficiency"]
    cores = np.unique(np.geomspace(16, 4096, 60).astype(int))
    fig, (a, b) = new_figure(2, width=5.2)
    for speed, c, style in (("measured", med["core_s"], "-"),
                            ("idle DEM speed", med["core_s_idle"], "--")):
        for (solver, t_master), colour in zip(pr["master_seconds"].items(),
                                              ("C0", "C2", "C1")):
            rows = [project(scene, med["rounds_per_step"], c, eff, t_master, [n],
                            res.get("balance"))["cores"][n] for n in cores]
            label = f"c {speed}, master {solver}"
            a.loglog(cores, [r["wall_hours"] for r in rows], style, color=colour, label=label)
            b.semilogx(cores, [100 * r["master_share"] for r in rows], style, color=colour,
                       label=label)
    a.plot([80], [24], "r*", ms=12, label="the authors (80 cores, ~24 h)")
    a.set_xlabel("cores (1 master + N−1 RVE ranks)")
    a.set_ylabel("wall hours per paper scene")
    a.set_title(f"cube CTC, 8192 RVEs, {med['rounds_per_step']:.1f} rounds per step")
    a.legend(fontsize=7)
    b.axhline(50, color="0.6", lw=0.8)
    b.set_xlabel("cores")
    b.set_ylabel("master's share of a round (%)")
    b.set_title("the master's serial work per round, 1024 elements")
    b.legend(fontsize=7)
    save(fig, path)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default=str(PAPER / "cube_ctc.toml"), help="the sliced scene")
    ap.add_argument("--steps", type=int, default=3, help="load steps of the slice")
    ap.add_argument("--workers", type=int, default=2, help="local workers of the slice")
    ap.add_argument("--cycles", type=int, default=3, help="slice runs (medians)")
    ap.add_argument("--out", default="runs/projection")
    ap.add_argument("--cores", type=int, nargs="+", default=[80, 256, 1024])
    ap.add_argument("--round-factor", type=float, default=0.65,
                    help="the rounds per step of a faster solver, as a factor of today's")
    ap.add_argument("--efficiency-from", default="runs/bench_parallel",
                    help="folder of studies/bench/parallel.py (its MPI efficiency is used)")
    ap.add_argument("--efficiency", type=float, help="use this parallel efficiency instead")
    ap.add_argument("--repeats", type=int, default=3, help="repeats of the timed solves")
    ap.add_argument("--nice", type=int, default=19, help="niceness of the slice runs")
    ap.add_argument("--json", help="write every number here")
    ap.add_argument("--figure", help="write the wall hours against cores here (PNG)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    log = lambda msg: print(msg, flush=True)  # noqa: E731
    sl = run_slice(a.scene, a.steps, a.workers, a.cycles, out, nice=a.nice, log=log)
    log("== the master's Newton solve at 1024 elements")
    m = master_solve(slice_tangents(sl["runs"][0]["folder"]), a.repeats, log=log)
    measured = efficiency_of(a.efficiency_from)
    eff, eff_source = a.efficiency, "--efficiency"
    if eff is None and measured:   # a cluster gives every rank its core: the efficiency
        mpi = "mpi, 2 RVE ranks"      # at the same DEM speed (the machine's load taken out)
        eff = measured["efficiency_same_speed"][mpi]
        eff_source = (f"{a.efficiency_from}: {mpi}, at the 1-worker runs' DEM speed "
                      f"({100 * eff:.1f} %; as measured on the shared machine "
                      f"{100 * measured['efficiency'][mpi]:.1f} %)")
    elif eff is None:
        eff, eff_source = 1.0, "none measured: 1.0"
    more = {}
    if measured:     # the rounds per step of a mesh of more than one element
        rows = measured["rows"]
        more["rounds of the default scene (6 elements)"] = statistics.median(
            r["rounds"] for r in rows) / measured["steps"]
    balance = (lambda ppr: balance_at(measured, ppr)) if measured else None
    pr = projection(sl, m, min(1.0, eff), a.cores, a.round_factor, more, balance)
    pr["balance_source"] = (f"{a.efficiency_from}: contiguous blocks of the default scene"
                            if measured else "none: 1")
    res = dict(slice=sl, master=m, projection=pr, efficiency_source=eff_source,
               target=targets(pr, a.round_factor))
    print_report(res)
    print(f"efficiency from {eff_source}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1, default=float))
    if a.figure:
        figure({**res, "balance": balance}, a.figure)
        print(f"figure: {a.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
