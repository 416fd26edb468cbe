"""FEM cost of one Newton iteration (the FEM's share of a coupled step), linear elastic.

For cube meshes of 128, 1024 and 8192 20-node hexahedra (8 Gauss points each) it times, as
medians of a few repeats:

* assembly: trial geometry (det J, B), ∇Δu at all Gauss points, internal force ∫Bᵀσ,
  follower pressure load, and the tangent K = ∫BᵀDB scattered into the free-DOF CSR
  pattern (eqs. 2–5) — everything the FEM does per iteration except the material call;
* solve: the linear solve of the tangent system (SuperLU for <= 20k free DOFs, else
  Jacobi-preconditioned BiCGSTAB, the ``auto`` choice of ``SolverOptions``); both solvers
  are timed where affordable.

Usage: ``python -m studies.bench fem [--sizes 128 1024 8192] [--repeats 3]``
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from coupled.fem import HexS2Rule, LinearElastic, Solver, SolverOptions, cube_mesh, platen_bc
from coupled.fem.element import jacobian_quality, volume_geometry

MESHES = {128: (4, 4, 8), 1024: (8, 8, 16), 8192: (16, 16, 32)}


def timed_median(f, repeats, clock=time.perf_counter):
    """(median seconds of ``repeats`` calls of f by ``clock``, the last result)."""
    ts, out = [], None
    for _ in range(repeats):
        t = clock()
        out = f()
        ts.append(clock() - t)
    return float(np.median(ts)), out


def newton_system(n_elements: int):
    """The cube of ``n_elements`` (a key of MESHES) with a linear-elastic material, its
    Solver, the seconds the Solver took to build, and ``assemble(du, tangent=None)``:
    everything the FEM does per Newton iteration except the material call and the solve
    (trial geometry, ∇Δu, internal and pressure forces, K with the material's tangent or
    the Gauss-point ``tangent`` (G,3,3,3,3) given), returning (K, f, H)."""
    spec = cube_mesh(size=(0.05, 0.05, 0.1), elements=MESHES[n_elements])
    rule = HexS2Rule()
    mat = LinearElastic(50e6, 0.3, spec.n_elements * 8, initial_stress=-1e5 * np.eye(3))
    t = time.perf_counter()
    s = Solver(spec, mat, platen_bc(spec), SolverOptions(rtol_force=1e-3, anderson=0,
                                                         predictor="tangent"), pressure=1e5)
    setup = time.perf_counter() - t
    asm = s.asm

    def assemble(du, tangent=None):
        x = s.x + du
        jacobian_quality(x[spec.conn], rule)
        g = volume_geometry(x[spec.conn], rule)
        H = asm.gradient(s.geom, du)
        f = asm.pressure_force(x, 1e5) - asm.internal_force(g, mat.stress)
        K, _ = asm.stiffness(g, mat.tangent if tangent is None else tangent, x, 1e5)
        return K, f, H

    return spec, s, setup, assemble


def bench(n_elements: int, repeats: int, solvers: list[str]):
    spec, s, setup, assemble_at = newton_system(n_elements)
    asm = s.asm
    rng = np.random.default_rng(0)
    du = 1e-6 * rng.standard_normal((spec.n_nodes, 3))

    def assemble():
        return assemble_at(du)

    t_asm, (K, f, _) = timed_median(assemble, repeats)
    rhs = f[asm.free_dofs] + 1e-3 * rng.standard_normal(asm.n_free)
    res = {}
    for name in solvers:
        s.opt.linear_solver = name
        res[name] = timed_median(lambda: s._solve(K, rhs), repeats)[0]
    return dict(elements=spec.n_elements, gauss=spec.n_elements * 8, dofs=spec.n_dofs,
                free=asm.n_free, nnz=asm.nnz, setup=setup, assembly=t_asm, solve=res)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[128, 1024, 8192])
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    print(f"{'elements':>8} {'Gauss':>6} {'DOFs':>7} {'nnz(K)':>9} {'setup s':>8} "
          f"{'assembly s':>10} {'us/Gauss':>9} {'solver':>9} {'solve s':>8} {'us/Gauss':>9}")
    for n in a.sizes:
        solvers = ["splu", "bicgstab"] if n <= 1024 else ["bicgstab"]
        r = bench(n, a.repeats if n <= 1024 else max(1, min(a.repeats, 2)), solvers)
        for i, (name, ts) in enumerate(r["solve"].items()):
            head = (f"{r['elements']:>8} {r['gauss']:>6} {r['dofs']:>7} {r['nnz']:>9} "
                    f"{r['setup']:>8.2f} {r['assembly']:>10.3f} "
                    f"{1e6 * r['assembly'] / r['gauss']:>9.1f}") if i == 0 else " " * 63
            print(f"{head} {name:>9} {ts:>8.3f} {1e6 * ts / r['gauss']:>9.1f}", flush=True)
    print("setup = Solver construction (sparsity pattern, once per run); assembly and solve are "
          "per Newton iteration.\nFor scale: one 1000-particle RVE call of 100 DEM steps costs "
          "~125 ms (docs/results.md, studies/bench/rve.py), i.e. ~125,000 us per Gauss point.")


if __name__ == "__main__":
    main()
