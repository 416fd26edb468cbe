"""Prediction errors on held-out rows: relative RMSEs of the stress increment and tangent."""
from __future__ import annotations

import numpy as np

from . import features as F


def _rel_rmse(pred, true):
    num = np.sum((pred - true) ** 2)
    den = np.sum(true ** 2)
    return float(np.sqrt(num / den)) if den > 0 else float("nan")


def errors(stress_pred, tangent_pred, stress_before, stress, tangent) -> dict:
    """Errors of predicted (stress, tangent) against the true ones, over all rows.

    ``stress_increment_rel_rmse`` = sqrt(Σ|Δσ_pred − Δσ|² / Σ|Δσ|²) (Frobenius norms,
    Δσ = sym σ − sym σ_before); ``tangent_rel_rmse`` = sqrt(Σ|D_pred − D|² / Σ|D|²);
    ``stress_rel_rmse`` likewise on σ itself. ``per_component``: RMSE of each Voigt
    component divided by the RMS of its block (all 6 Δσ or all 21 D components), so that
    near-zero components are not blown up.
    """
    s0 = F.sym(np.asarray(stress_before, float))
    ds_true = F.sym(np.asarray(stress, float)) - s0
    ds_pred = F.sym(np.asarray(stress_pred, float)) - s0
    tangent = np.asarray(tangent, float)
    tangent_pred = np.asarray(tangent_pred, float)
    out = {
        "rows": int(len(s0)),
        "stress_increment_rel_rmse": _rel_rmse(ds_pred, ds_true),
        "tangent_rel_rmse": _rel_rmse(tangent_pred, tangent),
        "stress_rel_rmse": _rel_rmse(F.sym(np.asarray(stress_pred, float)),
                                     F.sym(np.asarray(stress, float))),
    }
    per = {}
    blocks = ((F.stress_to_voigt(ds_pred), F.stress_to_voigt(ds_true), F.OUTPUT_NAMES[:6]),
              (F.tangent_to_voigt21(tangent_pred), F.tangent_to_voigt21(tangent),
               F.OUTPUT_NAMES[6:]))
    for vp, vt, names in blocks:
        scale = np.sqrt(np.mean(vt ** 2))
        rmse = np.sqrt(np.mean((vp - vt) ** 2, axis=0))
        for name, e in zip(names, rmse):
            per[name.split("/")[0].replace("dD_", "D_")] = float(e / scale) if scale > 0 else float("nan")
    out["per_component"] = per
    return out


def assess(pred, stress_before, tangent_before, grad_du, stress, tangent) -> dict:
    """A predictor's errors on rows with known answers, next to the baseline's.

    {"model": errors, "baseline": errors of D_before : ∇Δu (+ spin) and D_after = D_before
    (+ spin), "model_trusted": errors on the trusted rows only (absent if none),
    "trusted_fraction", "rows"}.
    """
    args = (stress_before, tangent_before, grad_du)
    truth = (stress_before, stress, tangent)
    r = pred.predict_details(*args)
    ds, db = F.baseline(*args)
    t = r.trusted
    out = {"model": errors(r.stress, r.tangent, *truth),
           "baseline": errors(F.sym(stress_before) + ds, db, *truth),
           "trusted_fraction": float(t.mean()) if len(t) else float("nan"),
           "rows": int(len(t))}
    if t.any():
        out["model_trusted"] = errors(r.stress[t], r.tangent[t], *(a[t] for a in truth))
    return out


def evaluate(model, paths, *, committed_only: bool = True) -> dict:
    """:func:`assess` of a model (a Predictor or a model file) on rve_solve files, plus
    ``same_data`` (the files are the training data: equal data_hash). Files of another
    schema major are refused."""
    from .data import load_training_data
    from .predictor import Predictor

    pred = model if isinstance(model, Predictor) else Predictor.load(model)
    data = load_training_data(paths, committed_only=committed_only)
    pred.check_schema(data.schema_version)
    out = assess(pred, data.stress_before, data.tangent_before, data.grad_du, data.stress,
                 data.tangent)
    return {**out, "same_data": data.data_hash == pred.data_hash}
