"""The benchmarks: one module each, run by one entry.

    python -m studies.bench                         every benchmark that needs no input
    python -m studies.bench rve fem coupled --steps 10
                                                    these, in this order; the words after a
                                                    benchmark's name are its own options
    python -m studies.bench coupled --help          a benchmark's options
    python -m studies.bench.coupled --steps 10      one benchmark, as a module

Each runs in a process of its own (they set OMP_NUM_THREADS before numpy loads, and some
measure their own process), one after the other; the first that fails stops the rest (exit
code: its own). Run them as modules (``python -m``), not as file paths: a file path puts
studies/bench/ first on sys.path, where ``coupled.py`` and ``surrogate.py`` would hide the
packages of the same names.
"""
from __future__ import annotations

import subprocess
import sys

BENCHES = {
    "rve": "the RVE engine: DEM steps/s, checkpoint and restore, a packing from the cache",
    "fem": "the FEM's share of a Newton iteration: assembly and linear solve, 128-8192 elements",
    "coupled": "the reference scheme's Newton levers on the bench scene, judged by its ensemble",
    "restore": "YADE's checkpoint restores against copy-on-write fork snapshots",
    "parallel": "parallel efficiency of the RVE pool: 1 and 2 local workers, MPI",
    "projection": "the paper's scale projected from a slice (reads runs/bench_parallel)",
    "memory": "resident memory per RVE in a worker (coupled/resources.py's constants)",
    "surrogate": "the warm start against the restore solvers (needs --model MODEL.pt)",
}
"""Every benchmark: its name (the module studies/bench/NAME.py) and what it measures."""
NEEDS_INPUT = {"surrogate": "--model MODEL.pt (femxdem train)"}
"""Benchmarks run only when named, with this input."""


def plan(argv: list[str]) -> list[tuple[str, list[str]]]:
    """[(benchmark, its options)] of a command line: a word that names a benchmark starts
    its group, the words after it are its options; none named: every one that needs no
    input, with its defaults."""
    groups: list[tuple[str, list[str]]] = []
    for word in argv:
        if word in BENCHES:
            groups.append((word, []))
        elif groups:
            groups[-1][1].append(word)
        else:
            raise SystemExit(f"python -m studies.bench: {word!r} is no benchmark; "
                             f"choose from {', '.join(BENCHES)} (options follow a name)")
    return groups or [(name, []) for name in BENCHES if name not in NEEDS_INPUT]


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__)
        print("benchmarks:\n" + "\n".join(f"  {n:<11} {what}" for n, what in BENCHES.items()))
        return 0
    chosen = plan(argv)
    if not argv:
        for name, needs in NEEDS_INPUT.items():
            print(f"studies.bench: {name} skipped (it needs {needs}: "
                  f"python -m studies.bench {name} --help)", flush=True)
    for i, (name, options) in enumerate(chosen):
        print(f"\n== studies.bench {name} {' '.join(options)}".rstrip(), flush=True)
        code = subprocess.call([sys.executable, "-m", f"studies.bench.{name}", *options])
        if code:
            print(f"studies.bench: {name} failed (exit {code}); {len(chosen) - 1 - i} more "
                  "not run", file=sys.stderr)
            return code
    return 0
