"""Benchmark of restores: YADE's checkpoint (``loadTmp``) against a copy-on-write fork of the
process that holds the RVEs (``[rve] restore``: docs/dem.md, "Restores").

    .venv/bin/python -m studies.bench restore [--sizes 300,1000] [--rves 32] [--repeats 15]
    .venv/bin/python -m studies.bench restore --scene [--steps 10] [--spe 1e5,3e5]

Part 1 (always): one process holds ``--rves`` resident RVEs of each size, each deformed once
(a contact network and a collider state, as in a run). Per RVE, medians and spread over
``--repeats``:

* normal step: a DEM step inside a solve (200 consecutive steps of one RVE);
* checkpoint: ``restore()`` (loadTmp) + the first step after it, RVE after RVE;
* fork: one fork of the whole process, the first step of every RVE in the child, its answer
  through a pipe, the child killed and reaped (what a trial round of the snapshot scheme adds
  to its solves), divided by the RVEs; split into fork, first step, exit; the child's minor
  page faults per RVE (copy-on-write copies) and the bit-for-bit check of the child's solve
  against the parent's own from the same state;
* end to end: the pool's own hosts (``RVEHost`` with checkpoints, ``ShardHost`` with a
  snapshot process), a step of 5 trials of a 2-DEM-step increment on every RVE: seconds per
  restored trial per RVE, everything included (restore, steps, homogenization, messages).

Part 2 (``--scene``): the scene (studies/scenes/bench.toml if it exists, else default.toml)
with ``rve.update = "restore"``, its first ``--steps`` load steps at each ``--spe``, with
checkpoint restores, fork restores and the authors' serialized transport, one after the
other in this run: wall per load step, wall per DEM solve, share outside DEM stepping, ratio
to serialized.

One core per process (OMP_NUM_THREADS=1). The machine is shared: read ratios and medians.
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import signal
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from coupled.dem.rve import RVE  # noqa: E402
from rve_sampling.packing import PackingSpec, prepare_packing  # noqa: E402

SCENES = Path(__file__).parents[1] / "scenes"   # studies/scenes


def dense_packing(n: int):
    e0 = 0.528 if n >= 300 else 0.56  # a 100-particle cell cannot pack below ~0.55
    return prepare_packing(PackingSpec(n_particles=n, void_ratio=e0, seed=1),
                           log=lambda m: print("   ", m, flush=True))


def spread(xs) -> dict:
    xs = sorted(xs)
    return dict(median=statistics.median(xs), min=xs[0], max=xs[-1],
                p90=xs[min(len(xs) - 1, int(round(0.9 * (len(xs) - 1))))])


def _minor_faults() -> int:
    return int(open("/proc/self/stat").read().rsplit(")", 1)[1].split()[7])


def _read_all(fd) -> bytes:
    data = b""
    while True:
        chunk = os.read(fd, 1 << 16)
        if not chunk:
            return data
        data += chunk


def fork_round(rves, steps: int = 1, solve=None):
    """One fork cycle: the child steps every RVE (or solves ``solve``), answers, is killed and
    reaped. Returns the child's timings and answer."""
    rd, wr = os.pipe()
    t0 = time.perf_counter()
    pid = os.fork()
    if pid == 0:
        os.close(rd)
        t1, f0 = time.perf_counter(), _minor_faults()
        marks = []
        for _ in range(steps):
            for r in rves:
                r.run_steps(1)
            if not marks:
                faults = _minor_faults() - f0     # those of the first step
            marks.append(time.perf_counter())
        stress = [r.solve(solve).stress for r in rves] if solve is not None else None
        os.write(wr, pickle.dumps((t1, marks, faults, stress)))
        os._exit(0)
    os.close(wr)
    t1, marks, faults, stress = pickle.loads(_read_all(rd))
    t2 = time.perf_counter()
    os.close(rd)
    os.kill(pid, signal.SIGKILL)
    os.waitpid(pid, 0)
    t3 = time.perf_counter()
    return dict(fork=t1 - t0, first=marks[0] - t1, second=(marks[1] - marks[0]) if steps > 1 else None,
                answer=t2 - marks[-1], exit=t3 - t2, total=t3 - t0, faults=faults, stress=stress)


def cow_fault_us(mb: int = 64, repeats: int = 5) -> float:
    """Microseconds per copy-on-write page fault on this machine (numpy pages, forked)."""
    a = np.ones(mb * 2 ** 20 // 8)
    v = a.view(np.uint8)
    out = []
    for _ in range(repeats):
        rd, wr = os.pipe()
        pid = os.fork()
        if pid == 0:
            t0 = time.perf_counter()
            v[::4096] = 7
            os.write(wr, pickle.dumps((time.perf_counter() - t0) / (len(v) // 4096)))
            os._exit(0)
        os.close(wr)
        out.append(pickle.loads(_read_all(rd)))
        os.close(rd)
        os.waitpid(pid, 0)
    return 1e6 * statistics.median(out)


def bench_size(n: int, n_rves: int, repeats: int) -> dict:
    packing = dense_packing(n)
    rves = [RVE(packing.path, label=f"r{k}") for k in range(n_rves)]
    g = np.zeros((3, 3))
    g[2, 2], g[0, 0], g[1, 1] = -2e-3, 7e-4, 7e-4
    for r in rves:
        r.solve(g)            # a deformed state: contacts and the collider's arrays
        r.checkpoint()
    # normal steps: inside a solve (200 consecutive steps of one RVE), and one step per RVE
    hot = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        rves[0].run_steps(200)
        hot.append((time.perf_counter() - t0) / 200)
    rves[0].restore()
    cold = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for r in rves:
            r.run_steps(1)
        cold.append((time.perf_counter() - t0) / n_rves)
    for r in rves:
        r.restore()
    # checkpoint restores: loadTmp + the first step, RVE after RVE
    restore, first = [], []
    for _ in range(repeats):
        a = b = 0.0
        for r in rves:
            t0 = time.perf_counter()
            r.restore()
            t1 = time.perf_counter()
            r.run_steps(1)
            a, b = a + t1 - t0, b + time.perf_counter() - t1
        restore.append(a / n_rves)
        first.append(b / n_rves)
    for r in rves:           # as in a run: the snapshot's state comes from a solve
        r.restore()
        r.solve(g)
    # fork restores: the snapshot scheme's cycle
    forks = [fork_round(rves, steps=2) for _ in range(repeats)]
    # bit for bit: every child's solve from the parent's state against the parent's own
    child = fork_round(rves, steps=1, solve=g)["stress"]
    own = []
    for r in rves:
        r.run_steps(1)
        own.append(r.solve(g).stress)
    same = all(np.array_equal(a, b) for a, b in zip(child, own))
    for r in rves:
        r.close()
    per = lambda k: [f[k] / n_rves for f in forks]  # noqa: E731
    return dict(
        n=n, rves=n_rves, hot_step=spread(hot), step_per_rve=spread(cold),
        ckpt_restore=spread(restore), ckpt_first=spread(first),
        ckpt_total=spread([a + b for a, b in zip(restore, first)]),
        fork=spread(per("fork")), fork_first=spread(per("first")),
        fork_second=spread(per("second")), fork_exit=spread([(f["answer"] + f["exit"]) / n_rves
                                                             for f in forks]),
        fork_total=spread([(f["total"] - f["second"]) / n_rves for f in forks]),
        faults=statistics.median([f["faults"] / n_rves for f in forks]),
        bit_identical=same)


def bench_hosts(n: int, n_rves: int, repeats: int) -> dict:
    """The pool's hosts end to end: seconds per restored trial per RVE."""
    from coupled.pool.host import Assignment, RVEHost, RVEOptions
    from coupled.pool.snapshot import ShardHost
    packing = dense_packing(n)
    g = np.zeros((3, 3))
    g[2, 2] = -1e-6          # ns = min_steps = 1, +1: two DEM steps per solve
    out = {}
    for name, host, restore in (("checkpoint", RVEHost(0), "checkpoint"),
                                ("fork", ShardHost(0), "fork")):
        opts = RVEOptions(min_steps=1, restore=restore)
        host.handle("load", (opts, [Assignment(k, str(packing.path), "p") for k in range(n_rves)]))
        # one committed step first (a deformed state, as in a run)
        host.handle("trial", ({k: 1000 * g for k in range(n_rves)}, 1e-3))
        host.handle("commit", None)
        times = []
        for rep in range(repeats):
            host.handle("trial", ({k: g for k in range(n_rves)}, 1e-6))      # first trial
            for t in range(4):                                                # 4 restores
                t0 = time.perf_counter()
                res = host.handle("trial", ({k: g * (2 + t + rep % 2) for k in range(n_rves)}, 1e-6))
                times.append((time.perf_counter() - t0) / n_rves)
                assert all(r.restored for r in res.values())
            host.handle("commit", None)
        host.handle("close", None)
        out[name] = spread(times)
    return out


def ms(s: dict, k="median") -> str:
    return f"{1e3 * s[k]:.3f}"


def part1(sizes, n_rves, repeats):
    rows, hosts = [], {}
    for n in sizes:
        print(f"== {n} particles, {n_rves} RVEs in one process", flush=True)
        rows.append(bench_size(n, n_rves, repeats))
        hosts[n] = bench_hosts(n, n_rves, max(3, repeats // 3))
    fault = cow_fault_us()
    print("\n| particles | normal step ms (in a solve) | 1 step per RVE in turn ms | "
          "checkpoint: loadTmp + 1st step ms | fork: fork + 1st step + exit ms | "
          "of which fork / 1st step / exit | 2nd step in the child ms | fork ÷ normal step | "
          "checkpoint ÷ normal step | checkpoint ÷ fork | COW faults per RVE | bit-identical |")
    print("|" + "---|" * 13)
    for r in rows:
        h = r["hot_step"]["median"]
        print(f"| {r['n']} | {ms(r['hot_step'])} | {ms(r['step_per_rve'])} | "
              f"{ms(r['ckpt_total'])} ({ms(r['ckpt_restore'])} + {ms(r['ckpt_first'])}) | "
              f"{ms(r['fork_total'])} | {ms(r['fork'])} / {ms(r['fork_first'])} / {ms(r['fork_exit'])} | "
              f"{ms(r['fork_second'])} | {r['fork_total']['median'] / h:.1f} | "
              f"{r['ckpt_total']['median'] / h:.1f} | "
              f"{r['ckpt_total']['median'] / r['fork_total']['median']:.1f} | {r['faults']:.0f} | "
              f"{'yes' if r['bit_identical'] else 'NO'} |")
    print("\nspread over the repeats (ms per RVE: min / median / p90 / max):")
    print("\n| particles | checkpoint: loadTmp + 1st step | fork: fork + 1st step + exit | "
          "fork max ÷ median |")
    print("|---|---|---|---|")
    for r in rows:
        c, f = r["ckpt_total"], r["fork_total"]
        print(f"| {r['n']} | {ms(c, 'min')} / {ms(c)} / {ms(c, 'p90')} / {ms(c, 'max')} | "
              f"{ms(f, 'min')} / {ms(f)} / {ms(f, 'p90')} / {ms(f, 'max')} | "
              f"{f['max'] / f['median']:.1f} |")
    print("\nend to end, the pool's hosts: one restored trial of a 2-DEM-step increment, per RVE "
          "(restore, steps, stress and tangent, messages), ms:")
    print("\n| particles | checkpoint (RVEHost) median [min, max] | fork (ShardHost) median "
          "[min, max] | checkpoint ÷ fork |")
    print("|---|---|---|---|")
    for n, h in hosts.items():
        c, f = h["checkpoint"], h["fork"]
        print(f"| {n} | {ms(c)} [{ms(c, 'min')}, {ms(c, 'max')}] | {ms(f)} [{ms(f, 'min')}, "
              f"{ms(f, 'max')}] | {c['median'] / f['median']:.1f} |")
    print(f"\ncopy-on-write page fault on this machine: {fault:.2f} µs per 4 KiB page "
          f"(numpy pages, forked child, median of 5)")
    print(f"{n_rves} RVEs per process, {repeats} repeats, one core")
    return dict(rows=rows, hosts={str(k): v for k, v in hosts.items()}, cow_fault_us=fault)


def part2(scene_path, steps, spes, out, cycles=1):
    from coupled.run import run_scene
    from coupled.scene import load_scene
    from rve_sampling.packing import packing_provider
    from studies.ensemble import first_steps
    variants = [("checkpoint restores (loadTmp)", {"rve.restore": "checkpoint"}),
                ("fork restores", {"rve.restore": "fork"}),
                ("serialized (authors)", {"parallel.transport": "serialized",
                                          "rve.restore": "checkpoint"})]
    base = load_scene(scene_path)
    common = first_steps(base, steps)
    provide = packing_provider(log=lambda m: None)
    rows = []
    for spe in spes:
        for cycle in range(cycles):      # the variants in turn, so that load drifts hit all
            for name, over in variants:
                sc = load_scene(scene_path, {**common, "rve.update": "restore",
                                             "rve.steps_per_strain": spe, **over})
                kind = over.get("parallel.transport", over["rve.restore"])
                folder = Path(out) / f"spe{spe:g}-{kind}-{cycle}"
                print(f"== {name}, {spe:g} DEM steps per unit strain: "
                      f"{common['loading.steps']} steps (cycle {cycle + 1}/{cycles})", flush=True)
                folder.parent.mkdir(parents=True, exist_ok=True)
                s = run_scene(sc, folder, provide, log=lambda m: None, overwrite=True)
                rows.append(_row(spe, cycle, name, s))
                print(f"   {s['seconds_per_step']:.2f} s per load step, "
                      f"{100 * s['outside_dem_stepping_share']:.1f} % outside DEM stepping",
                      flush=True)
    _scene_table(rows, scene_path, common, base, cycles)
    return rows


def _row(spe, cycle, name, s) -> dict:
    return dict(spe=spe, cycle=cycle, variant=name, completed=s["completed"],
                per_step=s["seconds_per_step"],
                per_solve=s["loop_seconds"] / max(1, s["dem_solves"]),
                outside=s["outside_dem_stepping_share"], solves=s["dem_solves"],
                restores=s["restores"], dem_steps=s["dem_steps"],
                newton=float(np.mean(s["newton_iterations"])))


def _scene_table(rows, scene_path, common, base, cycles) -> None:
    print(f"\nscene {scene_path} with rve.update = restore, first {common['loading.steps']} load "
          f"steps, {base.specimen.elements} elements, {base.rve.particles}-particle RVEs, "
          f"backend {base.parallel.backend} ({base.parallel.workers or os.cpu_count()} workers)\n")
    print("| DEM steps per unit strain | cycle | variant | s / load step | s / DEM solve | "
          "solve vs serialized | outside DEM stepping | outside ms / solve | µs / DEM step | "
          "DEM solves | restores | Newton its/step |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        ser = next(x for x in rows if x["spe"] == r["spe"] and x["cycle"] == r["cycle"]
                   and x["variant"].startswith("serialized"))
        stepping = r["per_solve"] * (1 - r["outside"])          # DEM stepping per solve
        r["us_per_dem_step"] = 1e6 * stepping * r["solves"] / max(1, r["dem_steps"])
        print(f"| {r['spe']:g} | {r['cycle'] + 1} | {r['variant']} | {r['per_step']:.2f} | "
              f"{r['per_solve']:.4f} | "
              f"{ser['per_solve'] / r['per_solve']:.2f}x | {100 * r['outside']:.1f} % | "
              f"{1e3 * r['per_solve'] * r['outside']:.1f} | {r['us_per_dem_step']:.0f} | "
              f"{r['solves']} | {r['restores']} | {r['newton']:.1f} |")
        r["vs_serialized"] = ser["per_solve"] / r["per_solve"]
    print("\n(the machine is shared: µs / DEM step, the critical path's DEM stepping per DEM "
          "step of all workers, shows how fast the DEM stepped during each variant; the "
          "outside-stepping time per solve is what the transport and restores add)")
    if cycles > 1:
        print(f"\nmedians over {cycles} cycles (per cycle: the variants one after the other)\n")
        print("| DEM steps per unit strain | variant | s / load step | s / DEM solve | "
              "solve vs serialized: median [min, max] | outside DEM stepping |")
        print("|---|---|---|---|---|---|")
        for spe in sorted({r["spe"] for r in rows}):
            for name in dict.fromkeys(r["variant"] for r in rows):
                rs = [r for r in rows if r["spe"] == spe and r["variant"] == name]
                med = lambda k: statistics.median(r[k] for r in rs)  # noqa: E731
                ratios = [r["vs_serialized"] for r in rs]
                print(f"| {spe:g} | {name} | {med('per_step'):.2f} | {med('per_solve'):.4f} | "
                      f"{statistics.median(ratios):.2f}x [{min(ratios):.2f}, {max(ratios):.2f}] | "
                      f"{100 * med('outside'):.1f} % |")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="300,1000")
    ap.add_argument("--rves", type=int, default=32, help="RVEs held by the forked process")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--scene", action="store_true", help="part 2: the scene benchmark too")
    ap.add_argument("--scene-file", default=None)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--spe", default="1e5,3e5", help="DEM steps per unit strain of part 2")
    ap.add_argument("--cycles", type=int, default=1,
                    help="part 2: run the variants in turn this many times (medians)")
    ap.add_argument("--out", default="runs/bench_restore")
    ap.add_argument("--json", help="write the numbers as JSON here too")
    ap.add_argument("--skip-rve", action="store_true", help="part 2 only")
    a = ap.parse_args(argv)
    report = {}
    if not a.skip_rve:
        report["rve"] = part1([int(n) for n in a.sizes.split(",")], a.rves, a.repeats)
    if a.scene:
        scene = a.scene_file or str(SCENES / "bench.toml")
        if not Path(scene).exists():
            scene = str(SCENES / "default.toml")
        report["scene"] = part2(scene, a.steps, [float(x) for x in a.spe.split(",")], a.out,
                                a.cycles)
    if a.json:
        Path(a.json).write_text(json.dumps(report, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
