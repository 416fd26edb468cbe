"""The ``femxdem`` command line: one subcommand per user task."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from rve_sampling.packing import packing_provider  # noqa: F401  (scripts import it from here)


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


def _parse_overrides(items):
    import tomllib
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or "." not in key:
            raise ValueError(f"--set expects section.key=value, got {item!r}")
        try:
            out[key] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = value
    return out


def _cmd_run(args) -> int:
    from coupled.scene import load_scene
    scene = load_scene(args.scene, _parse_overrides(args.set))
    if scene.parallel.backend == "mpi":
        from mpi4py import MPI
        if MPI.COMM_WORLD.Get_rank() > 0:
            from coupled.pool import mpi_worker_loop
            mpi_worker_loop()
            return 0
    from coupled.run import run_scene
    out = Path(args.out) if args.out else Path("runs") / scene.scene.name
    predictor = None
    if args.surrogate:
        from data_schema import SCHEMA_VERSION
        from surrogate import Predictor
        predictor = Predictor.load(args.surrogate)
        predictor.check_schema(SCHEMA_VERSION)
    summary = run_scene(scene, out, packing_provider(), resume=args.resume, predictor=predictor)
    tb = summary["time_breakdown"]
    print(f"\n{out}: {summary['committed_substeps']} committed steps, peak sigma_a = "
          f"{summary['peak_axial_stress'] / 1e3:.1f} kPa, {summary['wall_seconds']:.1f} s "
          f"(dem {tb['dem']:.1f}, fem {tb['fem']:.1f}, transport {tb['transport']:.1f}, "
          f"logging {tb['logging']:.1f}, other {tb['other']:.1f})")
    figs = sorted((out / "figures").glob("*.png")) if (out / "figures").exists() else []
    if figs:
        print("figures:\n  " + "\n  ".join(str(f) for f in figs))
    return 0 if summary["completed"] else 1


def _cmd_dataset(args) -> int:
    from rve_sampling.dataset import generate, load_spec
    spec = load_spec(args.spec)
    s = generate(spec, Path(args.out))
    print(f"{args.out}: {s['records']} records ({s['paths']} paths x {s['increments']} "
          f"increments) in {s['seconds']:.1f} s")
    return 0


def _cmd_compare(args) -> int:
    from .compare import compare
    r = compare(args.pure, args.surrogate, args.out)
    print(r["verdict"])
    print(f"report: {Path(args.out) / 'report.html'}")
    return 0


def _cmd_report(args) -> int:
    from .report import report
    r = report(args.runs, args.out, rve_ref=not args.no_rve_reference,
               results_md=args.results_md, microstructure=not args.no_microstructure)
    print(f"report: {r['report_html']} and {r['report_md']} ({len(r['figures'])} figures)")
    if args.results_md:
        print(f"updated the report block of {args.results_md}")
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

    p = sub.add_parser("run", help="a coupled FEM×DEM run of a scene (TOML)")
    p.add_argument("scene")
    p.add_argument("--out", help="run folder (default runs/<scene name>)")
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override a scene value (repeatable), e.g. --set loading.steps=10")
    p.add_argument("--surrogate", metavar="MODEL.pt",
                   help="warm-start Newton with this predictor; the DEM verifies every step")
    p.set_defaults(func=_cmd_run)

    sub.add_parser("train", help="train the warm-start predictor on rve_solve records "
                   "(femxdem train --help)")

    p = sub.add_parser("compare", help="report: a surrogate-assisted run against a pure one")
    p.add_argument("pure")
    p.add_argument("surrogate")
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("report", help="section-4 report of coupled runs: curves against the "
                       "pure RVE, fields, two Gauss points, force chains, band angles, the paper's numbers")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders of `femxdem run`")
    p.add_argument("--out", required=True, help="report folder (report.md, report.html, figures/)")
    p.add_argument("--no-rve-reference", action="store_true",
                   help="skip the pure-RVE element tests (cached in OUT/rve_reference/)")
    p.add_argument("--no-microstructure", action="store_true",
                   help="skip the force chains and contact normals (no YADE)")
    p.add_argument("--results-md", metavar="FILE",
                   help="also put the report between <!-- report:begin/end --> in FILE")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("dataset", help="batch strain-path sampling on RVEs into an rve_solve file")
    p.add_argument("spec", help="dataset spec (TOML: [dataset], [rve], [parallel])")
    p.add_argument("--out", required=True, help="HDF5 file; an interrupted one is continued")
    p.set_defaults(func=_cmd_dataset)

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
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["train"]:  # the trainer has its own parser (and --help)
        from surrogate.cli import main_train
        return main_train(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError) as exc:  # bad input: SceneError is a ValueError
        if os.environ.get("FEMXDEM_DEBUG"):
            raise
        print(f"femxdem {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
