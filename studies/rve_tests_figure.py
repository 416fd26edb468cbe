"""docs/figures/rve_tests.png: CTC, CTE and PBC on one dense RVE, on one pair of axes.

    .venv/bin/python studies/rve_tests_figure.py [--particles 300] [--strain 0.08]
"""
from __future__ import annotations

import argparse
from pathlib import Path

from coupled.dem.element_tests import ElementTest, run_element_test
from coupled.dem.rve import RVE
from rve_sampling.packing import PackingSpec, prepare_packing
from studies.plotting import figure, save


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--particles", type=int, default=300)
    ap.add_argument("--strain", type=float, default=0.08)
    ap.add_argument("--out", default=str(Path(__file__).parents[1] / "docs" / "figures" / "rve_tests.png"))
    a = ap.parse_args(argv)
    p = prepare_packing(PackingSpec(n_particles=a.particles, void_ratio=0.528))
    fig, (a1, a2) = figure(2)
    for path in ("ctc", "cte", "pbc"):
        rve = RVE(p.path)
        h = run_element_test(rve, ElementTest(path=path, axial_strain=a.strain))
        rve.close()
        ea = 100 * h["axial_strain"]
        a1.plot(ea, h["deviator"] / 1e3, lw=1, label=path.upper())
        a2.plot(ea, 100 * h["volumetric_strain"], lw=1, label=path.upper())
        print(f"{path}: max deviator {h['deviator'].max() / 1e3:.1f} kPa, min {h['deviator'].min() / 1e3:.1f} kPa, "
              f"final eps_v {100 * h['volumetric_strain'][-1]:.2f} %")
    a1.set_xlabel("axial strain ε_a (%), compression +")
    a1.set_ylabel("σ_a − σ_r (kPa), compression +")
    a2.set_xlabel("axial strain ε_a (%), compression +")
    a2.set_ylabel("volumetric strain ε_v (%), compression +")
    a1.set_title(f"one RVE, {a.particles} particles, e0 = {p.void_ratio:.3f}, p0 = 100 kPa", fontsize=9)
    for ax in (a1, a2):
        ax.axhline(0, color="k", lw=0.5)
        ax.grid(alpha=0.3)
        ax.legend()
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    save(fig, a.out)
    print(a.out)


if __name__ == "__main__":
    main()
