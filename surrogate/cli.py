"""``femxdem train RVE_LOG.h5 [MORE.h5 ...] --out MODEL.pt``: the training command."""
from __future__ import annotations

import argparse
import sys


def build_parser(prog: str = "femxdem train") -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=prog, description="Train the warm start's learned Newton matrix on the secant "
        "pairs of rve_solve record files (restore runs' rve_log.h5, datasets with trial "
        "fans). Writes MODEL.pt, MODEL_curves.png and MODEL_metrics.json; exits 1 without "
        "writing when the model does not beat the eq. 9 tangent on held-out Gauss points.")
    ap.add_argument("files", nargs="+", help="rve_solve HDF5 files (not the benchmarked run's)")
    ap.add_argument("--out", required=True, help="model file to write (e.g. model.pt)")
    ap.add_argument("--members", type=int, default=5, help="ensemble size (>= 2)")
    ap.add_argument("--epochs", type=int, default=300, help=">= 1")
    ap.add_argument("--seed", type=int, default=0, help="split, initialization, batches")
    ap.add_argument("--lr", type=float, default=3e-3, help="Adam learning rate (cosine-decayed)")
    ap.add_argument("--batch-size", type=int, default=512, help="pairs per step; 0 = full batch")
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 64], help="hidden widths")
    ap.add_argument("--val-fraction", type=float, default=0.2,
                    help="fraction of the Gauss points / strain paths held out")
    ap.add_argument("--rotations", type=int, default=2,
                    help="randomly rotated copies of each training pair (0: none)")
    ap.add_argument("--weight-decay", type=float, default=0.0)
    ap.add_argument("--floor", type=float, default=0.05,
                    help="the learned matrix is never softer than this fraction of eq. 9")
    ap.add_argument("--min-rel", type=float, default=1e-2,
                    help="drop secant pairs with |s| below this fraction of |sym ∇Δu|")
    ap.add_argument("--max-rel", type=float, default=1.0,
                    help="drop secant pairs with |s| above this multiple of |sym ∇Δu|")
    ap.add_argument("--min-pressure", type=float, default=0.1,
                    help="drop pairs whose trial lost its mean pressure below this fraction "
                    "of the start state's")
    ap.add_argument("--ahead", type=int, default=3,
                    help="pair each trial with at most this many later trials")
    ap.add_argument("--allow-worse", action="store_true",
                    help="write the model even if it loses to eq. 9 on validation")
    ap.add_argument("--threads", type=int, default=1, help="torch threads while training")
    ap.add_argument("--kind", choices=("secant", "response"), default="secant",
                    help="secant: the Newton matrix of the corrections (secant pairs of "
                    "Newton trials); response: the step's first iterate (every solve against "
                    "its committed start state)")
    return ap


def main_train(argv=None) -> int:
    """Run the command; 0 on success, 1 when the model loses to eq. 9 (nothing written),
    2 on bad input (refused file, bad option value)."""
    from .train import ModelWorse, train

    args = build_parser().parse_args(argv)
    try:
        report = train(args.files, args.out, members=args.members, epochs=args.epochs,
                       lr=args.lr, seed=args.seed, val_fraction=args.val_fraction,
                       hidden=tuple(args.hidden), batch_size=args.batch_size,
                       weight_decay=args.weight_decay, rotations=args.rotations,
                       floor=args.floor, min_rel=args.min_rel, max_rel=args.max_rel,
                       ahead=args.ahead, min_pressure=args.min_pressure,
                       allow_worse=args.allow_worse, threads=args.threads, kind=args.kind)
    except ModelWorse as exc:
        print(f"femxdem train: {exc}", file=sys.stderr)
        return 1
    except (ValueError, FileNotFoundError, KeyError) as exc:
        print(f"femxdem train: error: {exc}", file=sys.stderr)
        return 2
    v = report.validation
    print(f"validation on {report.groups_val} held-out Gauss points ({v['pairs']} "
          f"{args.kind} pairs): relative RMSE of D_N : s against y")
    print(f"  eq. 9 tangent      {100 * v['eq9']:7.1f} %")
    print(f"  per-point secant   {100 * v['secant']:7.1f} %")
    print(f"  learned matrix     {100 * v['model']:7.1f} %   (trusted on "
          f"{100 * v['trusted_fraction']:.0f} % of the pairs)")
    if not v["beats_secant"]:
        print("  note: the learned matrix does not beat the per-point secant on validation")
    return 0


if __name__ == "__main__":
    sys.exit(main_train())
