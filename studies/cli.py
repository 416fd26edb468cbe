"""The ``femxdem`` command line: one subcommand per user task."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _cmd_validate(args) -> int:
    from data_schema import main_validate
    return main_validate(args.files)


def _packing_spec(args):
    from coupled.dem.engine import ContactModel
    from rve_sampling.packing import PackingSpec
    return PackingSpec(n_particles=args.particles, void_ratio=args.void_ratio,
                       pressure=args.pressure, seed=args.seed,
                       radius_min=args.radius_min, radius_max=args.radius_max,
                       contact=ContactModel())


def _cmd_rve_test(args) -> int:
    from coupled.dem.element_tests import ElementTest
    from .rve_test import run_rve_test
    spec = _packing_spec(args)
    test = ElementTest(path=args.path, axial_strain=args.strain, confining=args.confining,
                       steps_per_strain=args.steps_per_strain)
    diags = tuple(d for d in args.diagnostics.split(",") if d)
    from coupled.dem.engine import check_diagnostics
    check_diagnostics(diags)
    s = run_rve_test(spec, test, Path(args.out), diagnostics=diags)
    print(f"peak q = {s['peak_q'] / 1e3:.1f} kPa, final eps_v = {100 * s['final_volumetric_strain']:.2f} %, "
          f"{s['dem_steps']} DEM steps, {s['seconds']:.1f} s")
    return 0


def _cmd_packing(args) -> int:
    from rve_sampling.packing import prepare_packing
    p = prepare_packing(_packing_spec(args), log=print)
    print(f"{p.path}\n  e0={p.void_ratio:.4f} p0={p.pressure:.0f} Pa unbalanced={p.unbalanced_force:.4f} "
          f"friction during consolidation={p.consolidation_friction:.4f} "
          f"({'from cache' if p.from_cache else f'{p.dem_steps} DEM steps, {p.seconds:.1f} s'})")
    return 0


def _add_packing_args(p):
    g = p.add_argument_group("packing")
    g.add_argument("--particles", type=int, default=300, help="particles in the RVE (>= 10)")
    g.add_argument("--void-ratio", type=float, default=0.528, help="target e0 (dense 0.528, loose 0.707)")
    g.add_argument("--pressure", type=float, default=1e5, help="consolidation pressure p0, Pa")
    g.add_argument("--seed", type=int, default=1)
    g.add_argument("--radius-min", type=float, default=2e-3, help="m")
    g.add_argument("--radius-max", type=float, default=6e-3, help="m")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="femxdem", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("validate", help="check files against the data schema")
    p.add_argument("files", nargs="+")
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("packing", help="prepare (or find in the cache) a consolidated RVE packing")
    _add_packing_args(p)
    p.set_defaults(func=_cmd_packing)

    p = sub.add_parser("rve-test", help="pure-DEM element test (CTC, CTE, PBC) on one RVE")
    p.add_argument("--path", choices=["ctc", "cte", "pbc"], default="ctc")
    p.add_argument("--strain", type=float, default=0.05, help="final |axial strain|")
    p.add_argument("--confining", type=float, default=1e5, help="lateral pressure, Pa")
    p.add_argument("--steps-per-strain", type=float, default=1e5,
                   help="DEM steps per unit axial strain (loading rate)")
    p.add_argument("--diagnostics", default="void_ratio,fabric,fabric_anisotropy,coordination_number",
                   help="comma-separated diagnostics to record")
    p.add_argument("--out", required=True)
    _add_packing_args(p)
    p.set_defaults(func=_cmd_rve_test)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:
        print(f"femxdem {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
