"""``python -m studies.localization NAME [--out DIR] [--archive]``: one run of the localization
campaign (docs/localization.md).

NAME is a scene of studies/scenes/localization (``ctc``, ``pbc``, ``cte``, ``weak_ctc``,
``ctc_2x2x4``, ``pbc_2x2x4``); ``--scene PATH`` runs any scene file through the same machinery
(NAME then defaults to its file name). The run goes to ``runs/localization/NAME`` (``--out``):
kept when finished, resumed when interrupted (the same command again). At the start the
projected time at this machine's DEM speed, measured now; the run prints its ETA per step; at
the end the band (3D and on three planes) beside the theories. ``--archive`` copies the
finished run's record into studies/localization/records/NAME (``--records DIR``: another
folder) and prints its README row.
"""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from coupled.errors import UserError

PROG = "python -m studies.localization"


def build_parser() -> argparse.ArgumentParser:
    from .study import scene_names
    ap = argparse.ArgumentParser(prog=PROG, description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("name", nargs="?", help=f"the scene ({', '.join(scene_names())})")
    ap.add_argument("--scene", type=Path, help="run this scene file instead of NAME's")
    ap.add_argument("--out", type=Path, help="run folder (default runs/localization/NAME)")
    ap.add_argument("--archive", action="store_true",
                    help="copy the finished run's record into the records folder")
    ap.add_argument("--records", type=Path, default=None,
                    help="records folder of --archive (default studies/localization/records)")
    ap.add_argument("--speed", type=float, default=None,
                    help="DEM steps/s of one RVE on one core for the projection (default: "
                    "measured now on the scene's packing)")
    ap.add_argument("--analyse-only", action="store_true",
                    help="measure the finished run in --out again, run nothing")
    return ap


def main(argv=None) -> int:
    from .study import RECORDS, RUNS, analyse, run, scene_path, summary_lines
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        if args.scene is None and not args.name:
            raise UserError("give NAME or --scene PATH", f"e.g. {PROG} ctc")
        name = args.name or args.scene.stem
        scene = args.scene if args.scene is not None else scene_path(name)
        if not Path(scene).exists():
            raise UserError(f"scene {scene} not found", "check the path")
        out = args.out or RUNS / name
        if args.analyse_only:
            for line in summary_lines(analyse(out)):
                print(line)
            return 0
        dest = (args.records or RECORDS) / name if args.archive else None
        m = run(name, scene, out, archive_to=dest, speed=args.speed,
                command=f"{PROG} {shlex.join(argv)}", log=lambda s: print(s, flush=True))
        return 0 if m else 1
    except UserError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\n{PROG}: interrupted; the same command resumes the run from its last "
              "checkpoint", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
