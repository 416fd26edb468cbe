"""How close must a step's first iterate be for its straight DEM solve to commit at once?
(issues 22 and 23: the better first iterate, learned or not, pays only if it lands there.)

In the restore scheme every Newton round is a straight solve of its iterate from the
start-of-step state, so a run's log already holds the experiment: per committed attempt, the
iterates H_k (k = 0 … n-1) at every Gauss point, the committed one H* = H_(n-1), and each
round's force residual rf_k (summary.json). An iterate whose straight solve were within
rtol_force would have been committed, so every round before the last failed; how close the
failed ones came to H* is the precision a first iterate would need to do better:

    distance_k = |H_k - H*| / |H*|   (Frobenius norm over all Gauss points' ∇Δu)

    python -m studies.first_iterate RUN [RUN ...]

Given three or more runs of one scene (an ensemble's members), it also prints how far apart
their committed increments lie per load step (:func:`committed_spread`).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

WITHIN = (0.10, 0.05, 0.02)   # distances after which the rounds still needed are counted


def attempts(folder) -> list[dict]:
    """The committed attempts of a run: per attempt, the distance of each round's iterate to
    the committed one and the rounds' force residuals."""
    from data_schema import read_records
    folder = Path(folder)
    rec = read_records(folder / "rve_log.h5", ["iteration", "gauss_point", "grad_du",
                                               "committed"])
    residuals = json.loads((folder / "summary.json").read_text())["newton_residuals"]
    gp, it = rec["gauss_point"], rec["iteration"]
    points = np.unique(gp)
    committed = {g: np.flatnonzero((gp == g) & rec["committed"].astype(bool)) for g in points}
    own = {g: np.flatnonzero(gp == g) for g in points}
    out = []
    for j, rf in enumerate(residuals):
        n = len(rf)
        h = np.zeros((n, len(points), 3, 3))
        for p, g in enumerate(points):
            c = committed[g][j]
            rows = own[g][np.searchsorted(own[g], c) - n + 1: np.searchsorted(own[g], c) + 1]
            # (a cut step's sub-steps go on counting the failed attempt's iterations)
            if len(rows) != n or not np.all(np.diff(it[rows]) == 1):
                raise ValueError(f"{folder}: attempt {j} of point {g} is not {n} consecutive "
                                 "rounds")
            h[:, p] = rec["grad_du"][rows]
        star = np.linalg.norm(h[-1])
        out.append({"distance": [float(np.linalg.norm(h[k] - h[-1]) / star) for k in range(n)],
                    "rf": [float(f) for f in rf]})
    return out


def summary(runs) -> dict:
    """Over the runs' committed attempts with a failed round: the distance of the closest
    failed iterate (the last before the committed one, as a rule), its residual, and the first
    iterate's distance; over all committed attempts, the rounds still needed after the first
    iterate within each of WITHIN of the committed one (what a first iterate that good would
    have left)."""
    closest, closest_rf, first, rounds = [], [], [], []
    after = {x: [] for x in WITHIN}
    for run in runs:
        for a in attempts(run):
            rounds.append(len(a["rf"]))
            for x in WITHIN:   # rounds still needed once an iterate came within x
                k = next(i for i, d in enumerate(a["distance"]) if d <= x)
                after[x].append(len(a["rf"]) - 1 - k)
            if len(a["rf"]) < 2:
                continue
            d = np.asarray(a["distance"][:-1])
            k = int(np.argmin(d))
            closest.append(d[k])
            closest_rf.append(a["rf"][k])
            first.append(d[0])
    q = lambda v: {p: float(np.quantile(v, p / 100)) for p in (10, 50, 90)}
    return {"attempts": len(rounds), "committed_at_once": int(sum(r == 1 for r in rounds)),
            "closest_failed_distance": q(closest), "closest_failed_rf": q(closest_rf),
            "first_iterate_distance": q(first),
            "rounds_after_within": {x: q(v) for x, v in after.items()}}


def committed_increments(folder) -> dict[int, np.ndarray]:
    """Per load step, every Gauss point's committed ∇Δu (a cut step's sub-steps summed:
    small increments add), points in index order."""
    from data_schema import read_records
    rec = read_records(Path(folder) / "rve_log.h5", ["step", "gauss_point", "grad_du",
                                                     "committed"])
    c = rec["committed"].astype(bool)
    steps, gp, h = rec["step"][c], rec["gauss_point"][c], rec["grad_du"][c]
    out = {}
    for s in np.unique(steps):
        at = steps == s
        points = np.unique(gp[at])
        out[int(s)] = np.array([h[at & (gp == g)].sum(axis=0) for g in points])
    return out


def committed_spread(runs) -> list[dict]:
    """How far apart equally valid runs (an ensemble's members) commit a load step: per step,
    each run's committed increment against the mean of the others', |H_k − H̄_(−k)| / |H̄|
    (quantiles 10 / 50 / 90 % over the runs). A first iterate cannot be asked to land closer
    to one run's committed increment than the runs' own increments lie apart."""
    inc = [committed_increments(r) for r in runs]
    common = sorted(set.intersection(*(set(i) for i in inc)))
    out = []
    for s in common:
        h = np.array([i[s] for i in inc])
        mean = h.mean(axis=0)
        d = [float(np.linalg.norm(h[k] - np.delete(h, k, axis=0).mean(axis=0))
                   / np.linalg.norm(mean)) for k in range(len(h))]
        out.append({"step": s + 1, **{p: float(np.quantile(d, p / 100)) for p in (10, 50, 90)}})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", help="restore-scheme run folders (rve_log.h5, "
                    "summary.json)")
    a = ap.parse_args(argv)
    s = summary(a.runs)
    pct = lambda d: " / ".join(f"{100 * v:.2g} %" for v in d.values())
    print(f"{s['attempts']} committed attempts, {s['committed_at_once']} at their first "
          "iterate")
    print("quantiles 10 / 50 / 90 %:")
    print(f"  first iterate's distance to the committed increment: "
          f"{pct(s['first_iterate_distance'])}")
    print(f"  closest failed iterate's distance:                  "
          f"{pct(s['closest_failed_distance'])}")
    print(f"  its force residual rf:                              "
          + " / ".join(f"{v:.3f}" for v in s["closest_failed_rf"].values()))
    for x, v in s["rounds_after_within"].items():
        print(f"  rounds still needed once an iterate was within {100 * x:.0f} %:    "
              + " / ".join(f"{r:.0f}" for r in v.values()))
    if len(a.runs) > 2:
        print("the runs' committed increments, each against the others' mean, per load step "
              "(quantiles 10 / 50 / 90 %):")
        for row in committed_spread(a.runs):
            print(f"  step {row['step']:3d}: " + " / ".join(f"{100 * row[p]:.2g} %"
                                                         for p in (10, 50, 90)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
