"""The section-4 study: every scene of ``studies/scenes/<scale>/`` run, then the report.

``python -m studies.report.section4 [--scale small|paper] [--only NAME...] [--report-only]``

Each scene ``studies/scenes/<scale>/<name>.toml`` runs into ``runs/<scale>/<name>`` with
``femxdem run`` in its own process (YADE never loads in this driver). A run whose
``summary.json`` says ``completed`` is skipped; one with a checkpoint continues from it
(``--resume``); so the study is resumable: start it again after a stop. Then
``femxdem report`` writes ``docs/section4/`` over every run of the scale that has results
(with the pure-RVE references of ``studies/report/rve_reference.py``, cached in
``docs/section4/rve_reference/``, unless ``--no-rve-reference``), and puts its Markdown
between the report markers of ``docs/results.md``.
Paper-scale scenes use MPI: pass ``--launcher "mpirun -n 80"``.
"""
from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def scenes(scale: str, only=None) -> list[Path]:
    folder = ROOT / "studies" / "scenes" / scale
    found = sorted(folder.glob("*.toml"))
    if not found:
        raise SystemExit(f"section4: no scenes in {folder}")
    if only:
        names = {p.stem for p in found}
        unknown = sorted(set(only) - names)
        if unknown:
            raise SystemExit(f"section4: unknown scene(s) {unknown}; {scale} has {sorted(names)}")
        found = [p for p in found if p.stem in set(only)]
    return found


def completed(run_dir: Path) -> bool:
    f = run_dir / "summary.json"
    if not f.exists():
        return False
    try:
        return bool(json.loads(f.read_text()).get("completed"))
    except (json.JSONDecodeError, OSError):
        return False


def _rel(p) -> str:
    """A path as the report shows it: relative to the repository when inside it."""
    p = Path(p)
    try:
        return str(p.resolve().relative_to(ROOT)) if p.is_absolute() or p.exists() else str(p)
    except ValueError:
        return str(p)


def femxdem(*args, launcher: str = "") -> list[str]:
    """``femxdem`` in a fresh process (run from the repository, paths relative to it)."""
    return [*shlex.split(launcher), sys.executable, "-m", "studies.cli",
            *(_rel(a) if isinstance(a, Path) else str(a) for a in args)]


def run_all(scale: str, runs_root: Path, only=None, launcher: str = "", log=print) -> list[str]:
    """Run the scenes not yet completed; return the names that failed."""
    failed = []
    for scene in scenes(scale, only):
        out = runs_root / scene.stem
        if completed(out):
            log(f"{scene.stem}: completed in {out}, skipped")
            continue
        resume = (out / "checkpoint" / "state.npz").exists()
        # a folder without a checkpoint holds a run killed before its first one: start anew
        cmd = femxdem("run", scene, "--out", out, *(["--resume"] if resume else ["--overwrite"]),
                      launcher=launcher)
        log(f"{scene.stem}: {'resuming' if resume else 'running'}: {shlex.join(cmd)}")
        t0 = time.perf_counter()
        r = subprocess.run(cmd, cwd=ROOT)
        ok = r.returncode == 0 and completed(out)
        log(f"{scene.stem}: {'done' if ok else f'FAILED (exit {r.returncode})'} in "
            f"{time.perf_counter() - t0:.0f} s")
        if not ok:
            failed.append(scene.stem)
    return failed


def make_report(scale: str, runs_root: Path, out: Path, results_md: Path | None,
                extra=(), log=print) -> int:
    dirs = [runs_root / p.stem for p in scenes(scale) if (runs_root / p.stem / "results.nc").exists()]
    if not dirs:
        log(f"section4: no run of {runs_root} has results yet: no report")
        return 1
    cmd = femxdem("report", *dirs, "--out", out,
                  *(["--results-md", results_md] if results_md else []), *extra)
    log(shlex.join(cmd))
    return subprocess.run(cmd, cwd=ROOT).returncode


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m studies.report.section4", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scale", choices=["small", "paper"], default="small")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="scene names (file stems) to run")
    ap.add_argument("--report-only", action="store_true", help="no runs: the report of what exists")
    ap.add_argument("--runs", type=Path, help="run folders' root (default runs/<scale>)")
    ap.add_argument("--report", type=Path, default=ROOT / "docs" / "section4",
                    help="report folder (default docs/section4)")
    ap.add_argument("--results-md", type=Path, default=ROOT / "docs" / "results.md",
                    help="file whose report block is replaced (default docs/results.md)")
    ap.add_argument("--no-results-md", action="store_true", help="leave results.md alone")
    ap.add_argument("--no-rve-reference", action="store_true")
    ap.add_argument("--launcher", default="", help='prefix of `femxdem run`, e.g. "mpirun -n 80"')
    args = ap.parse_args(argv)
    runs_root = args.runs or ROOT / "runs" / args.scale
    failed = [] if args.report_only else run_all(args.scale, runs_root, args.only, args.launcher)
    rc = make_report(args.scale, runs_root, args.report,
                     None if args.no_results_md else args.results_md,
                     extra=["--no-rve-reference"] if args.no_rve_reference else [])
    if failed:
        print(f"section4: failed runs: {', '.join(failed)} (start again to resume them)")
    return 1 if failed or rc else 0


if __name__ == "__main__":
    sys.exit(main())
