"""Selective re-solve, measured before it is built (issue 22, item 1's last lever).

In the restore scheme every Newton round re-solves every RVE over the step's whole increment.
A round could skip the Gauss points whose increment moved by less than the DEM's noise since
their last solve: their new solve would differ from the old one by noise only. Whether that
saves anything is the share of such points in the tail rounds. This study measures it from a
run's RVE log (rows: step, iteration, gauss_point, grad_du, stress, tangent):

- per point and round k >= 1 of an attempt, the move of the increment since round k - 1,
  δH = H_k - H_(k-1), and the stress change it predicts through the previous solve's
  homogenized tangent (eq. 9), |D_(k-1) : δH| / |σ_(k-1)|;
- the noise: the stress change the DEM shows when the increment hardly moves, i.e. the median
  |σ_k - σ_(k-1)| / |σ_(k-1)| over the point-rounds whose predicted change is in the lowest
  decile (path chaos: the same packing strained along two nearly equal paths ends apart);
- the share of tail point-rounds (k >= `tail_from`) whose predicted change is below that noise
  (and below fixed levels), how far their increment moved relative to the increment itself,
  and the share whose actual change was below the noise (what an oracle could skip).

    python -m studies.selective_resolve RUN [RUN ...] [--tail-from 2]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

LEVELS = (0.001, 0.003, 0.01)      # fixed relative stress-change levels, beside the noise


def point_rounds(log) -> dict:
    """Consecutive solves of one point within one attempt (an attempt restarts at iteration 0),
    as arrays over the point-rounds k >= 1: iteration k, |δH|/|H_k|, predicted and actual
    relative stress change."""
    from data_schema import read_records
    rec = read_records(Path(log), ["step", "iteration", "gauss_point", "grad_du", "stress",
                                   "tangent"])
    out = {"iteration": [], "moved": [], "predicted": [], "actual": []}
    gp = rec["gauss_point"]
    for g in np.unique(gp):
        rows = np.flatnonzero(gp == g)            # file order is solve order per point
        it, st = rec["iteration"][rows], rec["step"][rows]
        follows = (it[1:] == it[:-1] + 1) & (st[1:] == st[:-1])
        prev, cur = rows[:-1][follows], rows[1:][follows]
        dh = rec["grad_du"][cur] - rec["grad_du"][prev]
        s0 = np.linalg.norm(rec["stress"][prev], axis=(1, 2))
        pred = np.einsum("nijkl,nkl->nij", rec["tangent"][prev], dh)
        out["iteration"].append(it[1:][follows])
        out["moved"].append(np.linalg.norm(dh, axis=(1, 2))
                            / np.maximum(np.linalg.norm(rec["grad_du"][cur], axis=(1, 2)),
                                         1e-300))
        out["predicted"].append(np.linalg.norm(pred, axis=(1, 2)) / s0)
        out["actual"].append(np.linalg.norm(rec["stress"][cur] - rec["stress"][prev],
                                            axis=(1, 2)) / s0)
    return {k: np.concatenate(v) for k, v in out.items()}


def noise_floor(pr: dict) -> float:
    """The DEM's stress scatter where the increment hardly moves: the median actual change of
    the point-rounds in the lowest decile of predicted change."""
    low = pr["predicted"] <= np.quantile(pr["predicted"], 0.1)
    return float(np.median(pr["actual"][low]))


def selective_share(log, tail_from: int = 2) -> dict:
    """The share of tail point-rounds a selective re-solve could skip (see the module doc)."""
    pr = point_rounds(log)
    eta = noise_floor(pr)
    tail = pr["iteration"] >= tail_from
    p = pr["predicted"][tail]
    return {"point_rounds": int(tail.sum()), "noise": eta,
            "share_below_noise": float(np.mean(p < eta)) if len(p) else float("nan"),
            # an oracle that knew the new solve's answer could skip no more than this
            "share_actual_below_noise": float(np.mean(pr["actual"][tail] < eta))
            if len(p) else float("nan"),
            **{f"share_below_{lv:g}": float(np.mean(p < lv)) if len(p) else float("nan")
               for lv in LEVELS},
            "median_predicted": float(np.median(p)) if len(p) else float("nan"),
            "median_moved": float(np.median(pr["moved"][tail])) if len(p) else float("nan")}


def table(runs, tail_from: int = 2) -> str:
    head = ("| run | tail point-rounds | noise (of |σ|) | predicted change, median | "
            "increment moved, median | below noise | actually changed below noise | " +
            " | ".join(f"below {100 * lv:g} %" for lv in LEVELS) + " |")
    lines = [head, "|" + "---|" * (7 + len(LEVELS))]
    for run in runs:
        s = selective_share(Path(run) / "rve_log.h5", tail_from)
        lines.append(f"| {Path(run).name} | {s['point_rounds']} | {100 * s['noise']:.2f} % | "
                     f"{100 * s['median_predicted']:.2f} % | {100 * s['median_moved']:.1f} % | "
                     f"{100 * s['share_below_noise']:.1f} % | "
                     f"{100 * s['share_actual_below_noise']:.1f} % | " +
                     " | ".join(f"{100 * s[f'share_below_{lv:g}']:.1f} %" for lv in LEVELS)
                     + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="run folders with an rve_log.h5")
    ap.add_argument("--tail-from", type=int, default=2,
                    help="first Newton iteration (0-based) counted as the tail")
    a = ap.parse_args(argv)
    print(table(a.runs, a.tail_from))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
