"""``femxdem train DATA.h5 [DATA2.h5 ...] --out MODEL.pt``: the training command."""
from __future__ import annotations

import argparse
import sys


def build_parser(prog: str = "femxdem train") -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=prog, description="Train the warm-start surrogate on rve_solve record files "
        "(schema >= 1.1 with tangent_before). Writes MODEL.pt, MODEL_curves.png and "
        "MODEL_metrics.json.")
    ap.add_argument("files", nargs="+", help="rve_solve HDF5 files (datasets, coupled logs)")
    ap.add_argument("--out", required=True, help="model file to write (e.g. model.pt)")
    ap.add_argument("--members", type=int, default=5, help="ensemble size")
    ap.add_argument("--epochs", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0, help="split, initialization, batches")
    ap.add_argument("--lr", type=float, default=1e-2, help="Adam learning rate (cosine-decayed)")
    ap.add_argument("--batch-size", type=int, default=256, help="rows per step; 0 = full batch")
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 64], help="hidden widths")
    ap.add_argument("--val-fraction", type=float, default=0.2,
                    help="fraction of the strain paths / Gauss points held out")
    ap.add_argument("--rotations", type=int, default=4,
                    help="randomly rotated copies of each training row (0: none)")
    ap.add_argument("--weight-decay", type=float, default=0.0)
    ap.add_argument("--include-trials", action="store_true",
                    help="also train on uncommitted rows (Newton trials of coupled logs)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads while training")
    return ap


def main_train(argv=None) -> int:
    """Run the command; 0 on success, 2 on bad input (refused file, bad option value)."""
    from .train import train

    args = build_parser().parse_args(argv)
    try:
        report = train(args.files, args.out, members=args.members, epochs=args.epochs,
                       lr=args.lr, seed=args.seed, val_fraction=args.val_fraction,
                       hidden=tuple(args.hidden), batch_size=args.batch_size,
                       weight_decay=args.weight_decay, rotations=args.rotations,
                       committed_only=not args.include_trials, threads=args.threads)
    except (ValueError, FileNotFoundError, KeyError) as exc:
        print(f"femxdem train: error: {exc}", file=sys.stderr)
        return 2
    e = report.errors
    print("validation error per output (relative RMSE on held-out paths):")
    print(f"  stress increment  {100 * e['stress_increment_rel_rmse']:7.3f} %")
    print(f"  tangent           {100 * e['tangent_rel_rmse']:7.3f} %")
    print(f"  stress            {100 * e['stress_rel_rmse']:7.3f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main_train())
