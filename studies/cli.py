"""The ``femxdem`` command line: one subcommand per user task.

Every error a user can cause or meet ends with one line on stderr,
``femxdem COMMAND: error: <what, naming the file or key> — <what to do>``, and the exit code
2 (bad input), 1 (a failure while working) or 130 (Ctrl-C); ``--debug`` (anywhere on the
line, or FEMXDEM_DEBUG=1) shows the traceback instead. Nothing is overwritten unless
``--overwrite`` says so (``run`` continues a run with ``--resume``).
"""
from __future__ import annotations

import argparse
import errno
import os
import re
import shlex
import sys
from pathlib import Path

from coupled.errors import UserError
from data_schema import written_path
from rve_sampling.packing import packing_provider  # noqa: F401  (scripts import it from here)

from .ensemble.members import first_steps  # noqa: F401  (studies.convergence imports it from here)

EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_INTERRUPTED = 2, 1, 130


def _cmd_validate(args) -> int:
    from data_schema import main_validate
    return main_validate(args.files)


def _packing_spec(args):
    from coupled.dem.contact_model import ContactModel
    from rve_sampling.packing import PackingSpec
    return PackingSpec(n_particles=args.particles, void_ratio=args.void_ratio,
                       pressure=args.pressure, seed=args.seed,
                       radius_min=args.radius_min, radius_max=args.radius_max,
                       contact=ContactModel())


def _cmd_rve_test(args) -> int:
    from coupled.dem.element_tests import ElementTest
    from .report.rve_test import run_rve_test
    spec = _packing_spec(args)
    test = ElementTest(path=args.path, axial_strain=args.strain, confining=args.confining,
                       steps_per_strain=args.steps_per_strain)
    diags = tuple(d for d in args.diagnostics.split(",") if d)
    from coupled.dem.rve import check_diagnostics
    check_diagnostics(diags)
    s = run_rve_test(spec, test, Path(args.out), diagnostics=diags)
    print(f"peak q = {s['peak_q'] / 1e3:.1f} kPa, final eps_v = {100 * s['final_volumetric_strain']:.2f} %, "
          f"{s['dem_steps']} DEM steps, {s['seconds']:.1f} s")
    return 0


def _cmd_packing(args) -> int:
    from rve_sampling.packing import prepare_packing
    p = prepare_packing(_packing_spec(args), log=print)
    print(f"{p.path}\n  e0={p.void_ratio:.4f} p0={p.pressure:.0f} Pa unbalanced={p.unbalanced_force:.4f} "
          + (f"friction during consolidation={p.consolidation_friction:.4f} "
             if p.method == "friction" else "densified by frictionless strain cycling ")
          + f"({'from cache' if p.from_cache else f'{p.dem_steps} DEM steps, {p.seconds:.1f} s'})")
    return 0


def parse_overrides(items):
    import tomllib
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or "." not in key:
            raise UserError(f"--set expects section.key=value, got {item!r}",
                            "e.g. --set loading.steps=10")
        try:
            out[key] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = value
    return out


def _require_mpirun(args, what: str) -> None:
    """parallel.backend = 'mpi' outside mpirun would stop in MPI with a traceback (or wait
    for ranks that never come): say which command to use instead."""
    from coupled.resources import mpi_world_size
    if mpi_world_size() >= 2:
        return
    raise UserError(f"parallel.backend = 'mpi' needs at least 2 MPI ranks and {what} was not "
                    "started by mpirun",
                    f"run: mpirun -n K {_command_line(args)} (rank 0 the FEM, K-1 ranks the "
                    "RVEs; as root add --allow-run-as-root), or --set parallel.backend=local")


def _command_line(args, drop=(), add=()) -> str:
    """The command as the user typed it (``femxdem run ...``), without the words ``drop``
    and with the words ``add``: the command to suggest."""
    prog = sys.argv[0] if Path(sys.argv[0]).name == "femxdem" else "femxdem"
    return shlex.join([prog, *(a for a in args.argv if a not in drop), *add])


def _cmd_run(args) -> int:
    from coupled.resources import check_resources
    from coupled.run_folder import RunFolder
    from coupled.scene import load_scene
    scene = load_scene(args.scene, parse_overrides(args.set))
    if scene.parallel.backend == "mpi":
        _require_mpirun(args, "femxdem run")
        from mpi4py import MPI
        if MPI.COMM_WORLD.Get_rank() > 0:
            from coupled.pool import mpi_worker_loop
            mpi_worker_loop()
            return 0
    out = Path(args.out) if args.out else Path("runs") / scene.scene.name
    predictor = _load_predictor(args.surrogate) if args.surrogate else None
    estimate = check_resources(scene, force=args.force)
    # before any packing or DEM work; run.py prepares again and gets this same folder
    RunFolder.prepare(out, scene, resume=args.resume, overwrite=args.overwrite)
    print(estimate.text())
    args.out_path = out  # from here on a Ctrl-C leaves something in it
    from coupled.run import run_scene
    summary = run_scene(scene, out, packing_provider(), resume=args.resume, predictor=predictor)
    _print_run_summary(out, summary)
    return 0 if summary["completed"] else EXIT_FAILURE


def _load_predictor(path):
    from data_schema import SCHEMA_VERSION
    from surrogate import MatrixPredictor
    predictor = MatrixPredictor.load(path)
    predictor.check_schema(SCHEMA_VERSION)
    return predictor


def _print_run_summary(out: Path, summary: dict) -> None:
    tb = summary["time_breakdown"]
    done = "all" if summary["completed"] else "not all"
    print(f"\n{out}: {done} {summary['steps']} load steps done in "
          f"{summary['committed_substeps']} committed (sub)steps, peak sigma_a = "
          f"{summary['peak_axial_stress'] / 1e3:.1f} kPa, {summary['wall_seconds']:.1f} s "
          f"(dem {tb['dem']:.1f}, fem {tb['fem']:.1f}, transport {tb['transport']:.1f}, "
          f"logging {tb['logging']:.1f}, other {tb['other']:.1f})")
    figs = sorted((out / "figures").glob("*.png")) if (out / "figures").exists() else []
    if figs:
        print("figures:\n  " + "\n  ".join(str(f) for f in figs))


def _cmd_dataset(args) -> int:
    from rve_sampling.dataset import generate, load_spec, prepare_output
    spec = load_spec(args.spec)
    if spec.parallel.backend == "mpi":
        raise UserError(f"{args.spec}: [parallel].backend = 'mpi' is for femxdem run only",
                        "use backend = 'local' (or 'serial') for a dataset")
    prepare_output(spec, Path(args.out), overwrite=args.overwrite)
    s = generate(spec, Path(args.out))
    print(f"{args.out}: {s['records']} records ({s['paths']} paths x {s['increments']} "
          f"increments) in {s['seconds']:.1f} s")
    return 0


def _cmd_compare(args) -> int:
    from .ensemble.compare import compare
    r = compare(args.pure, args.surrogate, args.out, overwrite=args.overwrite, band=args.band,
                ensemble=args.ensemble)
    print(r["verdict"])
    for line in r["notes"]:
        print(line)
    print(f"report: {Path(args.out) / 'report.html'}"
          + "".join(f"\n  {Path(args.out) / f}" for f in r["figures"]))
    return 0 if r["ok"] else (1 if r["ok"] is False else 2)


def _cmd_band(args) -> int:
    """The retired band: a note, then ``femxdem ensemble`` with the same scene, folder,
    steps, realizations and overrides (``--members``, default 4)."""
    argv = ["ensemble", args.scene, "--out", args.out, "--members", str(args.members),
            "--steps", str(args.steps), "--realizations", str(args.realizations)]
    for item in args.set:
        argv += ["--set", item]
    print(f"femxdem band is retired in favour of femxdem ensemble (docs/ensemble.md); "
          f"running: femxdem {shlex.join(argv)}", file=sys.stderr, flush=True)
    return _cmd_ensemble(build_parser().parse_args(argv, namespace=argparse.Namespace(
        command="ensemble", argv=argv)))


def _cmd_ensemble(args) -> int:
    from .ensemble import PERTURBATION, study, study_overrides
    overrides = study_overrides(args.scene, parse_overrides(args.set), args.steps)
    _, lines = study(args.scene, args.out, members=args.members, extra=args.extra,
                     overrides=overrides, checks=args.checks, power=args.power,
                     variants=args.variants, realizations=args.realizations, only=args.only,
                     perturbation=args.perturbation or PERTURBATION, archive=args.archive,
                     log=lambda m: print(m, flush=True))
    print("\n".join(lines))
    print(f"ensemble: {Path(args.out) / 'ensemble.json'}")
    return 0


def _cmd_convergence(args) -> int:
    from .convergence.analysis import measure
    from .convergence.report import write_report
    from .convergence.study import Spec, run_study
    spec = Spec.load(args.spec)
    if not args.report_only:
        run_study(spec, args.out, knobs=args.knob, packings=not args.no_packings,
                  members=args.members, archive=args.archive, dry_run=args.dry_run,
                  log=lambda m: print(m, flush=True))
    if args.dry_run:
        return 0
    study = measure(spec, args.out)
    md = write_report(study, args.out, doc=args.doc)
    if args.frontier_doc:
        from .convergence.report import write_frontier
        write_frontier(study, args.frontier_doc,
                       made=Path(args.out) / f"convergence_{spec.path.stem}_frontier.png")
    print(md.read_text())
    print(f"report: {md}" + (f" and the block of {args.doc}" if args.doc else ""))
    return 0


def _cmd_report(args) -> int:
    from .report import write_report
    r = write_report(args.runs, args.out, overwrite=args.overwrite,
                     rve_ref=not args.no_rve_reference, results_md=args.results_md,
                     microstructure=not args.no_microstructure)
    print(f"report: {r['report_html']} and {r['report_md']} ({len(r['figures'])} figures)")
    if args.results_md:
        print(f"updated the report block of {args.results_md}")
    return 0


def _cmd_train(argv: list[str]) -> int:
    """The trainer's own parser (surrogate/cli.py) plus --overwrite; the output and input
    files are checked here, before any training."""
    from surrogate.cli import build_parser as train_parser, main_train
    from surrogate.train import check_inputs, check_output
    ap = train_parser()
    ap.add_argument("--overwrite", action="store_true",
                    help="replace an existing model file (and its curves and metrics)")
    args = ap.parse_args(argv)
    check_inputs(args.files)
    check_output(args.out, args.overwrite)
    return main_train([a for a in argv if a != "--overwrite"])


def _add_packing_args(p):
    g = p.add_argument_group("packing")
    g.add_argument("--particles", type=int, default=300, help="particles in the RVE (>= 10)")
    g.add_argument("--void-ratio", type=float, default=0.528, help="target e0 (dense 0.528, loose 0.707)")
    g.add_argument("--pressure", type=float, default=1e5, help="consolidation pressure p0, Pa")
    g.add_argument("--seed", type=int, default=1)
    g.add_argument("--radius-min", type=float, default=2e-3, help="m")
    g.add_argument("--radius-max", type=float, default=6e-3, help="m")


def _add_overwrite(p, what: str):
    p.add_argument("--overwrite", action="store_true", help=f"replace {what}")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="femxdem", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--debug", action="store_true",
                    help="show the traceback of an error (also after the command)")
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
    again = p.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue from the last checkpoint (same scene only)")
    again.add_argument("--overwrite", action="store_true",
                       help="replace the run in --out (its files only)")
    p.add_argument("--force", action="store_true",
                   help="start even when the run needs more memory than is available")
    p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                   help="override a scene value (repeatable), e.g. --set loading.steps=10")
    p.add_argument("--surrogate", metavar="MODEL.pt",
                   help="warm start: the Newton matrix learned by femxdem train where it is "
                   "trusted (the DEM evaluates every iterate and produces every committed state)")
    p.set_defaults(func=_cmd_run)

    sub.add_parser("train", help="train the warm start (a learned Newton matrix) on the secant pairs of "
                   "rve_solve records (femxdem train --help)")

    p = sub.add_parser("band", help="retired: runs femxdem ensemble with these arguments "
                       "(docs/ensemble.md)")
    p.add_argument("scene")
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=0, help="only the first N load steps")
    p.add_argument("--members", type=int, default=4, help="the ensemble's K members")
    p.add_argument("--realizations", type=int, default=0,
                   help="also judge K other packing seeds (the physics scatter)")
    p.add_argument("--set", action="append", default=[], metavar="section.key=value")
    p.set_defaults(func=_cmd_band)

    p = sub.add_parser("ensemble", help="the reference as a distribution: K pure runs "
                       "whose first Newton iterates are perturbed, tolerances per quantity, "
                       "and verdicts on the left-out, kept-out and chosen candidate runs")
    p.add_argument("scene")
    p.add_argument("--out", required=True, help="folder: member-KK/, kept_out/, check/, "
                   "power/, realization/, ensemble.json, ensemble.md (existing runs are kept "
                   "or resumed)")
    p.add_argument("--members", type=int, default=6, help="K members (at least 4)")
    p.add_argument("--extra", type=int, default=2,
                   help="perturbed runs kept out of the ensemble and judged (false fails)")
    p.add_argument("--checks", action="store_true", help="also judge the path variants that "
                   "should not matter: predictor, rtol_force x 29/30, Anderson - 1, serialized")
    p.add_argument("--power", action="store_true", help="also judge physics changes it must "
                   "fail: confining -1/-2/-3/-5 %%, and the incremental scheme")
    p.add_argument("--variants", action="store_true", help="also judge the cheaper solver "
                   "variants: rtol_force 0.05, 0.1, every load step in 2 sub-steps, a kept cut")
    p.add_argument("--realizations", type=int, default=0,
                   help="also judge K other packing seeds (the physics scatter)")
    p.add_argument("--only", nargs="+", metavar="NAME", help="of the --checks, --power and "
                   "--variants runs, only these (e.g. substeps-2 serialized): a costly "
                   "scene judges a few")
    p.add_argument("--perturbation", type=float, default=None, metavar="SIZE",
                   help="the members' relative first-iterate perturbation (default "
                   "studies.ensemble.PERTURBATION)")
    p.add_argument("--steps", type=int, default=0, help="only the first N load steps")
    p.add_argument("--archive", metavar="DIR", default=None,
                   help="a folder of run records (scene, summary, results.nc, the log's DEM "
                   "work; ~0.2 MB a run): its finished runs seed --out, and each run's record "
                   "is added as it finishes, so the study can be committed and resumed on "
                   "another machine (studies/ensembles/)")
    p.add_argument("--set", action="append", default=[], metavar="section.key=value")
    p.set_defaults(func=_cmd_ensemble)

    p = sub.add_parser("convergence", help="refinement study of the reference's numerical "
                       "knobs (tolerance, load step, DEM rate): levels x perturbed members, "
                       "the packing scatter, limits and what accuracy costs (docs/convergence.md)")
    p.add_argument("spec", help="the study's TOML file (studies/refinement/*.toml)")
    p.add_argument("--out", required=True, help="folder: levels/POINT/member-KK, "
                   "packings/POINT/member-00, convergence.md and its figures (finished runs "
                   "are kept, interrupted ones resumed)")
    p.add_argument("--archive", metavar="DIR", default=None, help="the run records' folder "
                   "(default: the spec's archive): seeds --out, takes each finished run")
    p.add_argument("--knob", nargs="+", metavar="NAME", help="only these knobs' sequences "
                   "(no packings)")
    p.add_argument("--members", type=int, default=None, help="members per level (default: "
                   "the spec's)")
    p.add_argument("--no-packings", action="store_true", help="no packing or RVE-size runs")
    p.add_argument("--dry-run", action="store_true", help="list the runs, run none")
    p.add_argument("--report-only", action="store_true",
                   help="report the finished runs under --out, run nothing")
    p.add_argument("--doc", metavar="PAGE", default=None, help="also write the report into "
                   "this markdown page's block of the study (figures in its figures/)")
    p.add_argument("--frontier-doc", metavar="PAGE", default=None, help="also write the "
                   "error-against-cost figure and the cheapest-setting table into this page's "
                   "block of the study (docs/accuracy_vs_time.md)")
    p.set_defaults(func=_cmd_convergence)

    p = sub.add_parser("compare", help="report: a candidate run against the perturbed "
                       "ensemble of the reference (exit 1 on FAIL)")
    p.add_argument("pure", metavar="REFERENCE_RUN",
                   help="the run drawn as the reference (with --ensemble: one of its members)")
    p.add_argument("surrogate", metavar="CANDIDATE_RUN")
    p.add_argument("--out", required=True)
    p.add_argument("--ensemble", metavar="ENSEMBLE_DIR",
                   help="a folder made by femxdem ensemble: the verdict (without it or "
                   "--band: no verdict, exit 2)")
    p.add_argument("--band", metavar="BAND_DIR",
                   help="retired: a folder of the old femxdem band (--ensemble comes first)")
    _add_overwrite(p, "an existing comparison report in --out")
    p.set_defaults(func=_cmd_compare)

    p = sub.add_parser("report", help="section-4 report of coupled runs: curves against the "
                       "pure RVE, fields, two Gauss points, force chains, band angles, the paper's numbers")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders of `femxdem run`")
    p.add_argument("--out", required=True, help="report folder (report.md, report.html, figures/)")
    _add_overwrite(p, "an existing report in --out (its rve_reference/ cache is kept)")
    p.add_argument("--no-rve-reference", action="store_true",
                   help="skip the pure-RVE element tests (cached in OUT/rve_reference/)")
    p.add_argument("--no-microstructure", action="store_true",
                   help="skip the force chains and contact normals (no YADE)")
    p.add_argument("--results-md", metavar="FILE",
                   help="also put the report between <!-- report:begin/end --> in FILE")
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("dataset", help="batch strain-path sampling on RVEs into an rve_solve file")
    p.add_argument("spec", help="dataset spec (TOML: [dataset], [rve], [parallel])")
    p.add_argument("--out", required=True,
                   help="HDF5 file; an interrupted one of the same spec is continued")
    _add_overwrite(p, "an existing dataset in --out")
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


# ------------------------------------------------------------------- errors, in one place
def explain(exc: BaseException, where=None) -> tuple[str, int]:
    """(one line: what, naming the file or key — what to do; exit code) of an error.

    ``where``: the folder or file the command writes (a run's folder), named when the error
    itself names none: a message never says "a file"."""
    from coupled.scene import SceneError
    from data_schema import SchemaError
    from rve_sampling.packing import UnreachableTarget
    full = _disk_full(exc, where)
    if full:
        return (f"disk full while writing {full} — free space, then start the command again "
                "(a run: with --resume)", EXIT_FAILURE)
    if isinstance(exc, UnreachableTarget):
        return (f"{exc} — choose another [rve].void_ratio or a larger [rve].void_ratio_tol",
                EXIT_BAD_INPUT)
    if isinstance(exc, (UserError, SceneError, SchemaError, ValueError)):
        # UserError: RunFolderError, ResourceError, ModelFileError, the checks of outputs;
        # SceneError, SchemaError: scene keys and data files, named in their messages
        return _one_line(exc), EXIT_BAD_INPUT
    if isinstance(exc, OSError):
        return _os_error(exc, where)
    if isinstance(exc, RuntimeError):
        return _one_line(exc), EXIT_FAILURE
    return (f"internal error ({type(exc).__name__}: {_one_line(exc)}) — rerun with --debug "
            "for the traceback and report it", EXIT_FAILURE)


_UNNAMED = "an output the error does not name"


def _disk_full(exc: BaseException, where=None) -> str | None:
    """What was being written when the disk filled up (None: not a full disk): the first
    name along the error and the errors it came from (a writer's :func:`data_schema.writing`
    attaches one; HDF5 puts one in its message, in any exception type), else ``where``."""
    full, named = False, None
    while exc is not None:
        text = str(exc)
        if ((isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT))
                or f"errno = {errno.ENOSPC}," in text or "No space left on device" in text):
            full = True
        if named is None:
            found = re.search(r"filename = '([^']+)'", text)
            named = written_path(exc) or (found.group(1) if found else None)
        exc = exc.__cause__ or exc.__context__
    if not full:
        return None
    return os.fspath(named or where or _UNNAMED)


def _os_error(exc: OSError, where=None) -> tuple[str, int]:
    name = os.fspath(written_path(exc) or where or _UNNAMED)
    if isinstance(exc, FileNotFoundError):
        return f"{name} not found — check the path", EXIT_BAD_INPUT
    if isinstance(exc, IsADirectoryError):
        return f"{name} is a folder, not a file — give a file", EXIT_BAD_INPUT
    if isinstance(exc, PermissionError):
        return f"permission denied: {name} — choose another path or make it writable", EXIT_FAILURE
    return f"{name}: {exc.strerror or _one_line(exc)}", EXIT_FAILURE


def _one_line(exc, most: int = 4) -> str:
    """A multi-line message (a SchemaError's problems) as one line, the first ``most`` lines;
    a traceback inside it (a worker's) as its last line, the error (--debug shows it all)."""
    head, marker, trace = str(exc).partition("Traceback (most recent call last):")
    if marker:
        head += " " + ([t for t in trace.splitlines() if t.strip()] or [""])[-1].strip()
    lines = [line.strip().removeprefix("- ") for line in head.splitlines() if line.strip()]
    more = f"; ... ({len(lines) - most} more)" if len(lines) > most else ""
    return ("; ".join(lines[:most]) + more).replace(":; ", ": ") if lines else type(exc).__name__


def _interrupted(args) -> str:
    """What a Ctrl-C left: for a run, the steps on disk and how to continue."""
    out = getattr(args, "out_path", None)
    if getattr(args, "command", "") == "dataset":
        return (f"interrupted; the records committed so far are in {args.out} — start the same "
                "command again to continue")
    if out is None:
        return "interrupted"
    step, checkpoint = _committed_steps(out), _checkpoint_step(out)
    where = (f"interrupted at step {step + 1}; results up to the last committed step "
             f"({step}) are in {out}" if step else f"interrupted; no results in {out} yet")
    again = ("--resume", "--overwrite")
    if checkpoint is None:
        return (f"{where}; no checkpoint yet, so --resume cannot continue — start again with: "
                f"{_command_line(args, drop=again, add=['--overwrite'])}")
    return (f"{where} (last checkpoint: step {checkpoint}); continue with: "
            f"{_command_line(args, drop=again, add=['--resume'])}")


def _committed_steps(out: Path) -> int:
    """The last load step in out/results.nc (0 when there is none)."""
    try:
        import h5py
        with h5py.File(out / "results.nc", "r") as f:
            return int(f["step"][()].max())
    except (OSError, KeyError, ValueError):
        return 0


def _checkpoint_step(out: Path) -> int | None:
    try:
        import numpy as np
        with np.load(out / "checkpoint" / "state.npz") as z:
            return int(z["step_count"])
    except (OSError, KeyError, ValueError):
        return None


def main(argv=None) -> int:
    as_program = argv is None   # the femxdem command itself, not a call from Python
    argv = sys.argv[1:] if argv is None else list(argv)
    debug = "--debug" in argv or bool(os.environ.get("FEMXDEM_DEBUG"))
    argv = [a for a in argv if a != "--debug"]
    args = argparse.Namespace(command=argv[0] if argv else "", argv=argv)
    try:
        if args.command == "train":  # the trainer has its own parser (and --help)
            return _cmd_train(argv[1:])
        args = build_parser().parse_args(argv, namespace=args)
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"\nfemxdem {args.command}: {_interrupted(args)}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        if debug:
            raise
        message, code = explain(exc, getattr(args, "out_path", None) or getattr(args, "out", None))
        sys.stdout.flush()
        print(f"femxdem {args.command}: error: {message}", file=sys.stderr)
        if as_program and _disk_full(exc):
            # HDF5 crashes at interpreter exit closing a file whose write failed (SIGSEGV):
            # end as a kill would, which a run's files survive (journals, atomic renames)
            sys.stderr.flush()
            os._exit(code)
        return code


if __name__ == "__main__":
    sys.exit(main())
