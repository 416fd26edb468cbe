"""Training: record files -> a model file, its learning curves and its validation errors."""
from __future__ import annotations

import contextlib
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from coupled.errors import UserError
from coupled.run_folder import check_new_output

from . import features as F
from .data import load_training_data, split_by_group
from .metrics import assess
from .model import Ensemble
from .modelfile import ModelFileError, read_model, save_model
from .predictor import Predictor

RANGE_MARGIN = 0.05
"""Inputs may exceed the training range by this fraction of its width and stay trusted."""
SPREAD_QUANTILE, SPREAD_FACTOR = 0.95, 2.0
"""spread_threshold = SPREAD_FACTOR x the SPREAD_QUANTILE quantile of the validation spread."""


@dataclass
class TrainReport:
    """What :func:`train` wrote and measured (errors on the validation paths)."""

    model: str
    curves: str
    metrics: str
    errors: dict             # the model's validation errors (surrogate.metrics.errors)
    baseline: dict           # the same for the baseline D_before : ∇Δu, D_after = D_before
    trusted_fraction: float  # of validation rows
    spread_threshold: float
    rows_train: int
    rows_val: int
    groups_train: int
    groups_val: int
    data_hash: str
    schema_version: str
    seconds: float
    history: dict            # epoch, train_loss, val_loss (mean over members)


def check_inputs(paths) -> None:
    """Every training file exists and is a file (UserError naming the first that is not)."""
    for p in map(Path, paths):
        if not p.exists():
            raise UserError(f"data file {p} not found", "check the path")
        if p.is_dir():
            raise UserError(f"{p} is a folder, not a data file",
                            "give rve_solve HDF5 files (femxdem dataset, a run's rve_log.h5)")


def check_output(out, overwrite: bool) -> None:
    """The model file ``out`` and its side files may be written, checked before training:
    refused over another kind of file always, over a previous model unless ``overwrite``,
    and under a missing folder that femxdem would not create (run_folder.check_parent)."""
    out = Path(out)
    if out.is_file():
        try:
            read_model(out)
        except ModelFileError:
            raise UserError(f"--out {out} is not a femxdem model file",
                            "choose another --out: it would be replaced") from None
    for p in (out, *side_paths(out)):
        check_new_output(p, overwrite, "a femxdem model file and its curves and metrics")


def side_paths(out) -> tuple[Path, Path]:
    """(curves PNG, metrics JSON) written next to the model file ``out``."""
    out = Path(out)
    stem = out.with_suffix("") if out.suffix else out
    return Path(f"{stem}_curves.png"), Path(f"{stem}_metrics.json")


@contextlib.contextmanager
def _deterministic(threads: int):
    prev_det, prev_threads = torch.are_deterministic_algorithms_enabled(), torch.get_num_threads()
    torch.use_deterministic_algorithms(True)
    torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(prev_det)
        torch.set_num_threads(prev_threads)


def _standardization(a: np.ndarray):
    mean, std = a.mean(axis=0), a.std(axis=0)
    std = np.where(std > 1e-12 * np.maximum(1.0, np.abs(mean)), std, 1.0)  # constant columns
    return mean, std


def _loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-member loss (K,): mean squared error of the stress block + that of the tangent
    block (standardized units), so that 6 stress outputs weigh as much as 21 tangent ones."""
    se = (pred - target).pow(2)
    return se[..., :F.N_STRESS].mean(dim=(1, 2)) + se[..., F.N_STRESS:].mean(dim=(1, 2))


def augment(data, rows, rotations: int, seed: int):
    """(x, y) of the training rows plus ``rotations`` copies of each seen in a random frame
    (objectivity: the rotated state under the rotated increment gives the rotated response)."""
    sel = [a[rows] for a in (data.stress_before, data.tangent_before, data.grad_du,
                             data.stress, data.tangent)]
    xs, ys = [F.encode_inputs(*sel[:3])[0]], [F.encode_outputs(*sel)]
    rng = np.random.default_rng([int(seed), 7])
    for _ in range(int(rotations)):
        rot = F.rotate(F.random_rotations(len(sel[0]), rng), *sel)
        xs.append(F.encode_inputs(*rot[:3])[0])
        ys.append(F.encode_outputs(*rot))
    return np.concatenate(xs), np.concatenate(ys)


def fit(net: Ensemble, z_train, t_train, z_val, t_val, *, epochs: int, lr: float,
        batch_size: int, weight_decay: float, seed: int, log=print) -> dict:
    """Adam (cosine-decayed to lr/100) on every member at once; the learning curves."""
    zt, tt = torch.from_numpy(z_train).float(), torch.from_numpy(t_train).float()
    zv, tv = torch.from_numpy(z_val).float(), torch.from_numpy(t_val).float()
    n, k = len(zt), net.members
    bs = n if batch_size <= 0 or batch_size >= n else int(batch_size)
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(epochs, 1),
                                                       eta_min=lr * 1e-2)
    g = torch.Generator().manual_seed(int(seed) + 12345)
    record, show = max(1, epochs // 100), max(1, epochs // 10)
    hist = {"epoch": [], "train_loss": [], "val_loss": [], "val_loss_min": [],
            "val_loss_max": []}
    for epoch in range(1, epochs + 1):
        net.train()
        order = torch.argsort(torch.rand(k, n, generator=g), dim=1) if bs < n else None
        for b in range(0, n, bs):
            if order is None:
                pred, target = net(zt), tt.expand(k, -1, -1)
            else:
                idx = order[:, b:b + bs]
                pred, target = net(zt[idx]), tt[idx]
            opt.zero_grad(set_to_none=True)
            _loss(pred, target).sum().backward()
            opt.step()
        sched.step()
        if epoch % record == 0 or epoch == epochs:
            net.eval()
            with torch.no_grad():
                lt = _loss(net(zt), tt.expand(k, -1, -1))
                lv = _loss(net(zv), tv.expand(k, -1, -1))
            hist["epoch"].append(epoch)
            hist["train_loss"].append(float(lt.mean()))
            hist["val_loss"].append(float(lv.mean()))
            hist["val_loss_min"].append(float(lv.min()))
            hist["val_loss_max"].append(float(lv.max()))
            if epoch % show == 0 or epoch == epochs:
                log(f"epoch {epoch:5d}  train loss {hist['train_loss'][-1]:.4e}  "
                    f"val loss {hist['val_loss'][-1]:.4e}")
    net.eval()
    return hist


def train(paths, out, *, members: int = 5, epochs: int = 300, lr: float = 1e-2,
          seed: int = 0, val_fraction: float = 0.2, hidden=(64, 64), batch_size: int = 256,
          weight_decay: float = 0.0, rotations: int = 4, committed_only: bool = True,
          threads: int = 1, log=print) -> TrainReport:
    """Train an ensemble on rve_solve files ``paths``; write ``out`` (model file),
    ``<out>_curves.png`` and ``<out>_metrics.json``.

    The validation set is whole groups (file, run_id, path_id, gauss_point), drawn with
    ``seed``; the training rows are augmented with ``rotations`` randomly rotated copies
    each. ``batch_size <= 0`` means full batch. The same inputs, seed and ``threads`` give
    bit-identical models.
    """
    if members < 2:
        raise ValueError(f"members must be >= 2 (the guard uses the ensemble's spread), "
                         f"got {members}")
    check_inputs(paths)
    t0 = time.perf_counter()
    data = load_training_data(paths, committed_only=committed_only)
    tr, va = split_by_group(data.groups, val_fraction, seed)
    args = (data.stress_before, data.tangent_before, data.grad_du)
    x, _ = F.encode_inputs(*args)
    y = F.encode_outputs(*args, data.stress, data.tangent)
    x_tr, y_tr = augment(data, tr, rotations, seed)
    x_mean, x_std = _standardization(x_tr)
    y_mean, y_std = _standardization(y_tr)
    z_tr, t_tr = (x_tr - x_mean) / x_std, (y_tr - y_mean) / y_std
    z, t = (x - x_mean) / x_std, (y - y_mean) / y_std
    log(f"training data: {len(data)} rows, {len(np.unique(data.groups))} paths from "
        f"{len(data.files)} file(s), schema {data.schema_version}, hash {data.data_hash[:12]}"
        + (f" ({data.dropped} rows with p_before <= 0 or zero grad_du dropped)"
           if data.dropped else ""))
    log(f"split by path (seed {seed}): train {int(tr.sum())} rows / "
        f"{len(np.unique(data.groups[tr]))} paths (x{rotations + 1} with rotated copies), "
        f"validation {int(va.sum())} rows / {len(np.unique(data.groups[va]))} paths")

    settings = dict(members=members, epochs=epochs, lr=lr, seed=seed,
                    val_fraction=val_fraction, hidden=list(hidden), batch_size=batch_size,
                    weight_decay=weight_decay, rotations=rotations,
                    committed_only=committed_only,
                    threads=threads)
    with _deterministic(threads):
        net = Ensemble(F.N_INPUTS, F.N_OUTPUTS, members, hidden, "silu", seed)
        hist = fit(net, z_tr, t_tr, z[va], t[va], epochs=epochs, lr=lr,
                   batch_size=batch_size, weight_decay=weight_decay, seed=seed, log=log)

        tensor = lambda a: torch.from_numpy(np.asarray(a, np.float64))  # noqa: E731
        content = {
            "schema_version": data.schema_version, "data_hash": data.data_hash,
            "network": net.config(),
            "state_dict": {k: v.detach().clone() for k, v in net.state_dict().items()},
            "input_names": list(F.INPUT_NAMES), "output_names": list(F.OUTPUT_NAMES),
            "x_mean": tensor(x_mean), "x_std": tensor(x_std),
            "y_mean": tensor(y_mean), "y_std": tensor(y_std),
            "x_min": tensor(z_tr.min(axis=0)), "x_max": tensor(z_tr.max(axis=0)),
            "range_margin": RANGE_MARGIN, "spread_threshold": math.inf,
            "spread_calibration": {}, "validation": {}, "history": hist,
            "training": {**settings, "files": [os.path.abspath(f) for f in data.files],
                         "rows_train": int(tr.sum()), "rows_val": int(va.sum()),
                         "rows_train_augmented": int(len(z_tr)),
                         "groups_train": int(len(np.unique(data.groups[tr]))),
                         "groups_val": int(len(np.unique(data.groups[va]))),
                         "dropped_rows": data.dropped, "torch": str(torch.__version__)},
        }
        # calibrate the spread guard on the validation paths, then measure
        val = tuple(a[va] for a in (*args, data.stress, data.tangent))
        spread = Predictor(content, net).predict_details(*val[:3]).spread
        q = float(np.quantile(spread, SPREAD_QUANTILE))
        content["spread_threshold"] = SPREAD_FACTOR * q
        content["spread_calibration"] = {"quantile": SPREAD_QUANTILE,
                                         "factor": SPREAD_FACTOR, "validation_quantile": q}
        content["validation"] = assess(Predictor(content, net), *val)
    model_err, base_err = content["validation"]["model"], content["validation"]["baseline"]
    trusted_fraction = content["validation"]["trusted_fraction"]
    content["training"]["seconds"] = time.perf_counter() - t0

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_model(content, out)
    curves, metrics = side_paths(out)
    report = TrainReport(
        model=str(out), curves=str(curves), metrics=str(metrics), errors=model_err,
        baseline=base_err, trusted_fraction=trusted_fraction,
        spread_threshold=content["spread_threshold"], rows_train=int(tr.sum()),
        rows_val=int(va.sum()), groups_train=content["training"]["groups_train"],
        groups_val=content["training"]["groups_val"], data_hash=data.data_hash,
        schema_version=data.schema_version, seconds=time.perf_counter() - t0, history=hist)
    metrics.write_text(json.dumps({**asdict(report), "errors_trusted_rows":
                                   content["validation"].get("model_trusted"),
                                   "settings": content["training"]},
                                  indent=1))
    plot_curves(report, curves)
    log(f"validation ({report.rows_val} rows, {report.groups_val} paths): stress increment "
        f"rel RMSE {100 * model_err['stress_increment_rel_rmse']:.2f} % (baseline "
        f"D_before:grad_du {100 * base_err['stress_increment_rel_rmse']:.2f} %), tangent "
        f"rel RMSE {100 * model_err['tangent_rel_rmse']:.2f} % (baseline D_before "
        f"{100 * base_err['tangent_rel_rmse']:.2f} %), trusted "
        f"{100 * report.trusted_fraction:.1f} %")
    log(f"wrote {out}, {curves}, {metrics} ({report.seconds:.1f} s)")
    return report


def plot_curves(report: TrainReport, path) -> None:
    """Learning curves (log scale) and validation error per output, as a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    h = report.history
    fig = Figure(figsize=(12, 4.5), dpi=110)
    FigureCanvasAgg(fig)
    ax, bx = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.6]})
    ax.semilogy(h["epoch"], h["train_loss"], label="train (mean of members)")
    ax.semilogy(h["epoch"], h["val_loss"], label="validation (mean of members)")
    ax.fill_between(h["epoch"], h["val_loss_min"], h["val_loss_max"], alpha=0.25,
                    color="C1", label="validation, member range")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (MSE, standardized outputs)")
    ax.set_title(f"learning curves ({report.rows_train} train / {report.rows_val} val rows)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    names = list(report.errors["per_component"])
    pos = np.arange(len(names))
    bx.bar(pos - 0.2, [report.baseline["per_component"][n] for n in names], 0.4,
           label="baseline: eq. 9 tangent (D_before : ∇Δu, D_after = D_before)",
           color="0.7")
    bx.bar(pos + 0.2, [report.errors["per_component"][n] for n in names], 0.4,
           label="surrogate", color="C0")
    bx.set_yscale("log")
    bx.set_xticks(pos, names, rotation=90, fontsize=7)
    bx.set_ylabel("validation RMSE / RMS of its block")
    bx.set_title(f"validation error per output: Δσ {100 * report.errors['stress_increment_rel_rmse']:.2f} %, "
                 f"D {100 * report.errors['tangent_rel_rmse']:.2f} % (rel. RMSE)")
    bx.grid(True, axis="y", which="both", alpha=0.3)
    bx.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
