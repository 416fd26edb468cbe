"""The model file (``MODEL.pt``): a plain dict saved with ``torch.save``; writing and checking.

Keys (all required)::

    format "femxdem-newton-matrix", format_version 2
    schema_version   data schema of the training files ("1.2")
    data_hash        sha256 of the training pairs (surrogate.data.load_pairs)
    network          Ensemble.config(): n_in, n_out, members, hidden, activation
    state_dict       the ensemble's weights (float64)
    input_names      the feature layout (surrogate.features)
    x_mean, x_std    standardization of the inputs, float64 tensors
    x_min, x_max     range of the standardized inputs over the training pairs
    range_margin     fraction of (x_max - x_min) allowed beyond the range
    floor            D_N >= floor · D (surrogate.model.newton_matrix)
    spread_threshold ensemble spread above which a matrix is not trusted (fall back)
    spread_calibration  {quantile, factor, validation_quantile}
    training         settings, files, pair counts, seconds, torch version
    validation       the validation table: model, eq. 9, per-point secant (rel. RMSE)
    history          learning curves: epoch, train_loss, val_loss

Loaded with ``torch.load(weights_only=True)`` (no code is unpickled); a missing, foreign or
malformed file (the retired stress predictor's format 1 included) raises
:class:`ModelFileError` naming it.
"""
from __future__ import annotations

import os
import re
import warnings

import torch

from coupled.errors import UserError

from . import features as F
from .model import N_OUTPUTS, Ensemble

FORMAT, FORMAT_VERSION = "femxdem-newton-matrix", 2
_TENSORS = {"x_mean": F.N_INPUTS, "x_std": F.N_INPUTS, "x_min": F.N_INPUTS,
            "x_max": F.N_INPUTS}
_SCALARS = ("range_margin", "spread_threshold", "floor")
_DICTS = ("network", "state_dict", "spread_calibration", "training", "validation", "history")
_STRINGS = ("schema_version", "data_hash")


def save_model(content: dict, path) -> None:
    """Check ``content`` and write it (through a temporary file, renamed into place)."""
    content = {"format": FORMAT, "format_version": FORMAT_VERSION, **content}
    check_model(content, "model to save")
    path = os.fspath(path)
    tmp = f"{path}.tmp-{os.getpid()}"
    torch.save(content, tmp)
    os.replace(tmp, path)


class ModelFileError(UserError):
    """A model file that is missing or is not a femxdem model (the message names it)."""


def read_model(path) -> tuple[dict, Ensemble]:
    """(content, network) of a model file; ModelFileError if it is missing or not one."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ModelFileError(f"model file {path} not found",
                             "check the path (femxdem train RVE_LOG.h5 --out MODEL.pt writes one)")
    if os.path.isdir(path):
        raise ModelFileError(f"{path} is a folder, not a model file",
                             "give the MODEL.pt written by femxdem train")
    try:
        with warnings.catch_warnings():  # torch warns about pickle protocols of foreign files
            warnings.simplefilter("ignore")
            content = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling errors come in many types
        raise ModelFileError(f"{path}: not a femxdem model file "
                             f"(torch cannot read it: {_load_failure(exc)})",
                             "give the MODEL.pt written by femxdem train") from None
    return content, check_model(content, path)


def _load_failure(exc: Exception) -> str:
    """What torch.load found wrong, without its advice to load with weights_only=False
    (which would run code from the file)."""
    text = str(exc)
    found = re.search(r"WeightsUnpickler error:\s*(.+?)(?:\n\s*\n|Check the documentation|$)",
                      text, re.S)
    if found:
        text = found.group(1)
    first = text.strip().splitlines()[0] if text.strip() else ""
    return f"{type(exc).__name__}: {first[:200]}" if first else type(exc).__name__


def check_model(content, where) -> Ensemble:
    """The network of a model dict; ModelFileError naming the first problem otherwise."""
    def bad(msg):
        return ModelFileError(f"{where}: malformed model file: {msg}",
                              "retrain it with this version (femxdem train)")

    if not isinstance(content, dict) or content.get("format") != FORMAT:
        old = isinstance(content, dict) and content.get("format") == "femxdem-surrogate"
        raise bad("a stress predictor of the retired warm start (format 1); the warm "
                  "start is now a learned Newton matrix" if old
                  else f"expected a dict with format {FORMAT!r}")
    if content.get("format_version") != FORMAT_VERSION:
        raise bad(f"format_version {content.get('format_version')!r}, this code reads "
                  f"{FORMAT_VERSION}")
    for key in _STRINGS:
        if not isinstance(content.get(key), str):
            raise bad(f"{key} missing or not a string")
    for key in _DICTS:
        if not isinstance(content.get(key), dict):
            raise bad(f"{key} missing or not a dict")
    for key in _SCALARS:
        if not isinstance(content.get(key), float):
            raise bad(f"{key} missing or not a float")
    for key, n in _TENSORS.items():
        t = content.get(key)
        if not isinstance(t, torch.Tensor) or t.shape != (n,) or not torch.isfinite(t).all():
            raise bad(f"{key} must be a finite tensor of shape ({n},)")
    if list(content.get("input_names", ())) != list(F.INPUT_NAMES):
        raise bad("input_names differ from this code's features")
    if not (content["x_std"] > 0).all():
        raise bad("x_std must be positive")
    if not 0.0 < content["floor"] < 1.0:
        raise bad(f"floor {content['floor']} not in (0, 1)")
    if content.get("kind", "secant") not in ("secant", "response"):   # (no kind: secant)
        raise bad(f"kind {content.get('kind')!r}: must be 'secant' or 'response'")
    cfg = content["network"]
    if cfg.get("n_in") != F.N_INPUTS or cfg.get("n_out") != N_OUTPUTS:
        raise bad(f"network maps {cfg.get('n_in')} -> {cfg.get('n_out')}, features are "
                  f"{F.N_INPUTS} -> {N_OUTPUTS}")
    try:
        net = Ensemble(**cfg).double()
        net.load_state_dict(content["state_dict"], strict=True)
    except (KeyError, TypeError, RuntimeError, ValueError) as exc:
        raise bad(f"network / state_dict do not match ({exc})") from None
    return net.eval()
