"""Training of the learned Newton matrix: secant pairs -> a model file, its learning curves
and a validation table against the non-ML matrices it must beat.

The loss of a pair (state i, secant s, y) is the squared error of D_N : s against y in units
of p·|h|, h = |sym H_i| (a rate-independent response is homogeneous of degree one in the
increment; small secants, mostly noise, weigh little). The
validation table gives, on held-out Gauss points, the relative RMSE
sqrt(Σ|D_N:s − y|² / Σ|y|²) of the model, of the eq. 9 tangent (D_N = D) and of the per-point
secant of coupled.fem.secant (D softened along the point's previous committed increment,
where it has one). A model that does not beat eq. 9 is refused (:class:`ModelWorse`) unless
``allow_worse``; the secant comparison is reported, not enforced.
"""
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
from coupled.fem.secant import soften_along
from coupled.run_folder import check_new_output

from . import features as F
from .data import SecantPairs, load_pairs, split_by_group
from .model import N_OUTPUTS, Ensemble, newton_matrix
from .modelfile import ModelFileError, read_model, save_model
from .predictor import MatrixPredictor

RANGE_MARGIN = 0.05
"""Inputs may exceed the training range by this fraction of its width and stay trusted."""
SPREAD_QUANTILE, SPREAD_FACTOR = 0.95, 2.0
"""spread_threshold = SPREAD_FACTOR x the SPREAD_QUANTILE quantile of the validation spread."""
SECANT_FLOOR = 0.2
"""The per-point secant baseline's floor (coupled.fem.secant.soften_along's default, the
retired solver.secant_floor's)."""


class ModelWorse(UserError):
    """The trained model does not beat the eq. 9 tangent on the validation pairs."""


@dataclass
class TrainReport:
    """What :func:`train` wrote and measured (relative RMSE of D_N:s against y on the
    validation pairs)."""

    model: str
    curves: str
    metrics: str
    validation: dict         # {"model", "eq9", "secant"} rel. RMSE; "beats_eq9", "beats_secant"
    trusted_fraction: float  # of validation pairs
    spread_threshold: float
    pairs_train: int
    pairs_val: int
    groups_train: int
    groups_val: int
    data_hash: str
    schema_version: str
    seconds: float
    history: dict


def check_inputs(paths) -> None:
    """Every training file exists and is a file (UserError naming the first that is not)."""
    for p in map(Path, paths):
        if not p.exists():
            raise UserError(f"data file {p} not found", "check the path")
        if p.is_dir():
            raise UserError(f"{p} is a folder, not a data file",
                            "give rve_solve HDF5 files (a restore run's rve_log.h5)")


def check_output(out, overwrite: bool) -> None:
    """The model file ``out`` and its side files may be written, checked before training:
    refused over another kind of file always, over a previous model unless ``overwrite``."""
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


# ------------------------------------------------------------------ pairs -> tensors
def random_rotations(n: int, rng: np.random.Generator) -> np.ndarray:
    """n rotation matrices (n, 3, 3), uniformly distributed (QR of Gaussian matrices)."""
    q, r = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q = q * np.sign(np.diagonal(r, axis1=1, axis2=2))[:, None, :]
    q[np.linalg.det(q) < 0, :, 0] *= -1
    return q


def rotated(pairs: SecantPairs, q: np.ndarray) -> SecantPairs:
    """The pairs seen in frames rotated by q (n,3,3) (objectivity: a rotated state under a
    rotated increment answers the rotated stress)."""
    r2 = lambda t: np.einsum("nia,njb,nab->nij", q, q, t, optimize=True)  # noqa: E731
    d = np.einsum("nia,njb,nkc,nld,nabcd->nijkl", q, q, q, q, pairs.tangent, optimize=True)
    return SecantPairs(r2(pairs.stress), d, r2(pairs.grad_du), r2(pairs.s), r2(pairs.y),
                       r2(pairs.prev_s), r2(pairs.prev_y), pairs.groups,
                       pairs.schema_version, pairs.data_hash)


@dataclass
class _Tensors:
    z: torch.Tensor      # standardized inputs (n, N_INPUTS)
    D: torch.Tensor      # Mandel tangent / p (n, 6, 6)
    h: torch.Tensor      # Mandel increment (n, 6)
    s: torch.Tensor      # Mandel secant increment / |h| (n, 6)
    y: torch.Tensor      # Mandel stress change / (p |h|) (n, 6)


def _encode(pairs: SecantPairs):
    """F.encode_state of the pairs' states: (x, D, h, p)."""
    return F.encode_state(pairs.stress, pairs.tangent, pairs.grad_du)


def _tensors(pairs: SecantPairs, encoded, x_mean, x_std) -> _Tensors:
    """The training tensors of ``pairs``, whose states ``_encode`` gave ``encoded``."""
    x, D, h, p = encoded
    # in units of p·|h|: a pair's weight grows with its secant's size (small secants are
    # mostly the DEM's noise), as in the validation measure Σ|D_N:s − y|² / Σ|y|²
    nh = np.linalg.norm(h, axis=1)
    s = F.to_mandel(pairs.s) / nh[:, None]
    y = F.to_mandel(pairs.y) / (p * nh)[:, None]
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a, np.float64))  # noqa: E731
    return _Tensors(t((x - x_mean) / x_std), t(D / p[:, None, None]), t(h), t(s), t(y))


def _loss(net: Ensemble, b: _Tensors, floor: float) -> torch.Tensor:
    """Per-member mean squared error of D_N s against y (K,), in units of p|h|."""
    out = net(b.z)
    k = len(out)
    DN = newton_matrix(out, b.D.expand(k, *b.D.shape), b.h.expand(k, *b.h.shape), floor)
    r = torch.einsum("knij,nj->kni", DN, b.s) - b.y
    return r.pow(2).sum(-1).mean(-1)


def fit(net: Ensemble, tr: _Tensors, va: _Tensors, *, floor: float, epochs: int, lr: float,
        batch_size: int, weight_decay: float, seed: int, log=print) -> dict:
    """Adam (cosine-decayed to lr/100) on every member at once; the learning curves."""
    n, k = len(tr.z), net.members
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
        order = torch.randperm(n, generator=g)
        for b in range(0, n, bs):
            idx = order[b:b + bs]
            batch = _Tensors(*(getattr(tr, f)[idx] for f in ("z", "D", "h", "s", "y")))
            opt.zero_grad(set_to_none=True)
            _loss(net, batch, floor).sum().backward()
            opt.step()
        sched.step()
        if epoch % record == 0 or epoch == epochs:
            net.eval()
            with torch.no_grad():
                lt, lv = _loss(net, tr, floor), _loss(net, va, floor)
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


# ------------------------------------------------------------------ the validation table
def secant_error(tangent: np.ndarray, pairs: SecantPairs) -> float:
    """Relative RMSE sqrt(Σ|D:s − y|² / Σ|y|²) of Newton matrices (n,3,3,3,3) on pairs."""
    r = np.einsum("nijkl,nkl->nij", tangent, pairs.s) - pairs.y
    return float(np.sqrt((r ** 2).sum() / max((pairs.y ** 2).sum(), 1e-300)))


def baseline_matrices(pairs: SecantPairs) -> dict:
    """The non-ML Newton matrices of the pairs: eq. 9, and eq. 9 softened along the point's
    previous committed increment (coupled.fem.secant, floor SECANT_FLOOR; eq. 9 where the
    point has none)."""
    has = np.isfinite(pairs.prev_s).all(axis=(1, 2))
    s = np.where(has[:, None, None], pairs.prev_s, 0.0)
    y = np.where(has[:, None, None], pairs.prev_y, 0.0)
    size = np.abs(s).reshape(len(s), -1).max(axis=1)
    return {"eq9": pairs.tangent,
            "secant": soften_along(pairs.tangent, s, y, SECANT_FLOOR, valid=size > 0)}


def validation_table(predictor: MatrixPredictor, pairs: SecantPairs) -> dict:
    """Relative RMSE of the model (its fall-backs to eq. 9 where untrusted), eq. 9 and the
    per-point secant on ``pairs``; the model alone on the trusted pairs too."""
    D_N, trusted = predictor.matrix(pairs.stress, pairs.tangent, pairs.grad_du)
    base = baseline_matrices(pairs)
    table = {"pairs": len(pairs), "model": secant_error(D_N, pairs),
             **{k: secant_error(v, pairs) for k, v in base.items()},
             "trusted_fraction": float(trusted.mean())}
    if trusted.any():
        sub = pairs.select(trusted)
        table["model_trusted"] = secant_error(D_N[trusted], sub)
        table["eq9_trusted"] = secant_error(sub.tangent, sub)
    table["beats_eq9"] = bool(table["model"] < table["eq9"])
    table["beats_secant"] = bool(table["model"] < table["secant"])
    return table


def train(paths, out, *, members: int = 5, epochs: int = 300, lr: float = 3e-3,
          seed: int = 0, val_fraction: float = 0.2, hidden=(64, 64), batch_size: int = 512,
          weight_decay: float = 0.0, rotations: int = 2, floor: float = 0.05,
          min_rel: float = 1e-2, max_rel: float = 1.0, ahead: int = 3,
          min_pressure: float = 0.1, allow_worse: bool = False,
          threads: int = 1, kind: str = "secant", log=print) -> TrainReport:
    """Train on the secant pairs of rve_solve files ``paths``; write ``out`` (model file),
    ``<out>_curves.png`` and ``<out>_metrics.json``.

    Validation pairs are whole Gauss points (surrogate.data.split_by_group, ``seed``); the
    training pairs are augmented with ``rotations`` randomly rotated copies each. ``floor``:
    D_N >= floor · D. Raises ValueError on bad settings (before loading any data) and
    :class:`ModelWorse` — after writing nothing — when the model loses to eq. 9 on
    validation and not ``allow_worse``. The same inputs, seed and ``threads`` give
    bit-identical models. ``kind`` (surrogate.data.KINDS): "secant" learns the Newton matrix
    of the corrections, "response" the secant from the committed state (the first iterate).
    """
    for name, value, ok, allowed in (
            ("epochs", epochs, epochs >= 1, ">= 1 (0 epochs is an untrained model)"),
            ("members", members, members >= 2, ">= 2 (the guard uses the ensemble's spread)"),
            ("floor", floor, 0 < floor < 1, "in (0, 1)"),
            ("rotations", rotations, rotations >= 0, ">= 0")):
        if not ok:
            raise ValueError(f"{name} = {value!r}: must be {allowed}")
    check_inputs(paths)
    t0 = time.perf_counter()
    pairs = load_pairs(paths, min_rel=min_rel, max_rel=max_rel, ahead=ahead,
                       min_pressure=min_pressure, kind=kind)
    tr, va = split_by_group(pairs.groups, val_fraction, seed)
    train_pairs, val_pairs = pairs.select(tr), pairs.select(va)
    rng = np.random.default_rng([int(seed), 7])
    copies = [train_pairs] + [rotated(train_pairs, random_rotations(len(train_pairs), rng))
                              for _ in range(int(rotations))]
    encoded = [_encode(c) for c in copies]
    x_tr = np.concatenate([e[0] for e in encoded])
    x_mean, x_std = x_tr.mean(axis=0), x_tr.std(axis=0)
    x_std = np.where(x_std > 1e-12 * np.maximum(1.0, np.abs(x_mean)), x_std, 1.0)
    parts = [_tensors(c, e, x_mean, x_std) for c, e in zip(copies, encoded)]
    t_tr = _Tensors(*(torch.cat([getattr(p, f) for p in parts]) for f in ("z", "D", "h", "s", "y")))
    t_va = _tensors(val_pairs, _encode(val_pairs), x_mean, x_std)
    c = pairs.counts
    log(f"training data: {len(pairs)} {kind} pairs ({c['trials']} trials; dropped: "
        f"{c['dropped_small']} below min_rel {min_rel}, {c['dropped_large']} above max_rel "
        f"{max_rel}, {c['dropped_pressure']} at p below {min_pressure} of the start) from "
        f"{len(pairs.files)} file(s), schema {pairs.schema_version}, hash {pairs.data_hash[:12]}")
    log(f"split by Gauss point (seed {seed}): train {int(tr.sum())} pairs / "
        f"{len(np.unique(pairs.groups[tr]))} points (x{rotations + 1} with rotated copies), "
        f"validation {int(va.sum())} pairs / {len(np.unique(pairs.groups[va]))} points")
    settings = dict(members=members, epochs=epochs, lr=lr, seed=seed, val_fraction=val_fraction,
                    hidden=list(hidden), batch_size=batch_size, weight_decay=weight_decay,
                    rotations=rotations, floor=floor, min_rel=min_rel, max_rel=max_rel,
                    ahead=ahead, min_pressure=min_pressure,
                    threads=threads, kind=kind)
    with _deterministic(threads):
        net = Ensemble(F.N_INPUTS, N_OUTPUTS, members, hidden, "silu", seed).double()
        hist = fit(net, t_tr, t_va, floor=floor, epochs=epochs, lr=lr, batch_size=batch_size,
                   weight_decay=weight_decay, seed=seed, log=log)
        tensor = lambda a: torch.from_numpy(np.asarray(a, np.float64))  # noqa: E731
        content = {
            "schema_version": pairs.schema_version, "data_hash": pairs.data_hash,
            "kind": kind,
            "network": net.config(),
            "state_dict": {k: v.detach().clone() for k, v in net.state_dict().items()},
            "input_names": list(F.INPUT_NAMES),
            "x_mean": tensor(x_mean), "x_std": tensor(x_std),
            "x_min": tensor(t_tr.z.min(dim=0).values), "x_max": tensor(t_tr.z.max(dim=0).values),
            "range_margin": RANGE_MARGIN, "floor": float(floor),
            "spread_threshold": math.inf, "spread_calibration": {}, "validation": {},
            "history": hist,
            "training": {**settings, "files": [os.path.abspath(f) for f in pairs.files],
                         "counts": pairs.counts, "pairs_train": int(tr.sum()),
                         "pairs_val": int(va.sum()),
                         "groups_train": int(len(np.unique(pairs.groups[tr]))),
                         "groups_val": int(len(np.unique(pairs.groups[va]))),
                         "torch": str(torch.__version__)},
        }
        # calibrate the spread guard on the validation points, then measure
        spread = MatrixPredictor(content, net).details(
            val_pairs.stress, val_pairs.tangent, val_pairs.grad_du).spread
        q = float(np.quantile(spread, SPREAD_QUANTILE))
        content["spread_threshold"] = SPREAD_FACTOR * q
        content["spread_calibration"] = {"quantile": SPREAD_QUANTILE,
                                         "factor": SPREAD_FACTOR, "validation_quantile": q}
        table = validation_table(MatrixPredictor(content, net), val_pairs)
        content["validation"] = table
    content["training"]["seconds"] = time.perf_counter() - t0
    log(f"validation ({table['pairs']} pairs): relative RMSE of D_N:s against y — model "
        f"{100 * table['model']:.1f} %, eq. 9 {100 * table['eq9']:.1f} %, per-point secant "
        f"{100 * table['secant']:.1f} %; trusted {100 * table['trusted_fraction']:.1f} %")
    if not table["beats_eq9"] and not allow_worse:
        raise ModelWorse(
            f"the model does not beat the eq. 9 tangent on validation ({100 * table['model']:.1f} "
            f"% against {100 * table['eq9']:.1f} %); no model written",
            "more or other training data (restore logs of other scenes/seeds), more epochs, "
            "or --allow-worse to write it anyway")
    if not table["beats_eq9"]:
        log("warning: writing a model that loses to eq. 9 on validation (--allow-worse)")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_model(content, out)
    curves, metrics = side_paths(out)
    report = TrainReport(
        model=str(out), curves=str(curves), metrics=str(metrics), validation=table,
        trusted_fraction=table["trusted_fraction"], spread_threshold=content["spread_threshold"],
        pairs_train=int(tr.sum()), pairs_val=int(va.sum()),
        groups_train=content["training"]["groups_train"],
        groups_val=content["training"]["groups_val"], data_hash=pairs.data_hash,
        schema_version=pairs.schema_version, seconds=time.perf_counter() - t0, history=hist)
    metrics.write_text(json.dumps({**asdict(report), "settings": content["training"]}, indent=1))
    plot_curves(report, curves)
    log(f"wrote {out}, {curves}, {metrics} ({report.seconds:.1f} s)")
    return report


def plot_curves(report: TrainReport, path) -> None:
    """Learning curves (log scale) and the validation table, as a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    h, v = report.history, report.validation
    fig = Figure(figsize=(11, 4.2), dpi=110)
    FigureCanvasAgg(fig)
    ax, bx = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.4, 1]})
    ax.semilogy(h["epoch"], h["train_loss"], label="train (mean of members)")
    ax.semilogy(h["epoch"], h["val_loss"], label="validation (mean of members)")
    ax.fill_between(h["epoch"], h["val_loss_min"], h["val_loss_max"], alpha=0.25,
                    color="C1", label="validation, member range")
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss: |D_N:s − y|² / (p|h|)²")
    ax.set_title(f"learning curves ({report.pairs_train} train / {report.pairs_val} val pairs)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    names = ["eq9", "secant", "model"]
    bx.bar(range(3), [100 * v[n] for n in names], color=["0.6", "0.4", "C0"])
    bx.set_xticks(range(3), ["eq. 9 tangent", "per-point secant", "learned D_N"])
    bx.set_ylabel("validation rel. RMSE of D_N:s vs y (%)")
    bx.set_title(f"held-out Gauss points (trusted {100 * v['trusted_fraction']:.0f} %)")
    bx.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
