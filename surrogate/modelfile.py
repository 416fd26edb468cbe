"""The model file (``MODEL.pt``): a plain dict saved with ``torch.save``; writing and checking.

Keys (all required)::

    format "femxdem-surrogate", format_version 1
    schema_version   data schema of the training files ("1.1")
    data_hash        sha256 of the training rows (surrogate.data.load_training_data)
    network          Ensemble.config(): n_in, n_out, members, hidden, activation
    state_dict       the ensemble's weights (float32)
    input_names, output_names          the feature layout (surrogate.features)
    x_mean, x_std, y_mean, y_std       standardization, float64 tensors
    x_min, x_max     range of the standardized inputs over the training rows
    range_margin     fraction of (x_max - x_min) allowed beyond the range
    spread_threshold ensemble spread above which a prediction is not trusted
    spread_calibration  {quantile, factor, validation_quantile}
    training         settings, files, rows, groups, seconds, torch version
    validation       validation errors (surrogate.metrics.errors), model and baseline
    history          learning curves: epoch, train_loss, val_loss

Loaded with ``torch.load(weights_only=True)`` (no code is unpickled); a missing, foreign or
malformed file raises :class:`ModelFileError` (a ValueError) naming it.
"""
from __future__ import annotations

import os
import re
import warnings

import torch

from coupled.errors import UserError

from . import features as F
from .model import Ensemble

FORMAT, FORMAT_VERSION = "femxdem-surrogate", 1
_TENSORS = {"x_mean": F.N_INPUTS, "x_std": F.N_INPUTS, "x_min": F.N_INPUTS,
            "x_max": F.N_INPUTS, "y_mean": F.N_OUTPUTS, "y_std": F.N_OUTPUTS}
_SCALARS = ("range_margin", "spread_threshold")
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
                             "check the path (femxdem train DATA.h5 --out MODEL.pt writes one)")
    if os.path.isdir(path):
        raise ModelFileError(f"{path} is a folder, not a model file",
                             "give the MODEL.pt written by femxdem train")
    try:
        with warnings.catch_warnings():  # torch warns about pickle protocols of foreign files
            warnings.simplefilter("ignore")
            content = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unpickling errors come in many types
        raise ModelFileError(f"{path}: not a femxdem surrogate model file "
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
    """The network of a model dict; ValueError naming the first problem otherwise."""
    def bad(msg):
        return ModelFileError(f"{where}: malformed surrogate model file: {msg}")

    if not isinstance(content, dict) or content.get("format") != FORMAT:
        raise bad(f"expected a dict with format {FORMAT!r}")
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
    if list(content.get("input_names", ())) != list(F.INPUT_NAMES) or \
            list(content.get("output_names", ())) != list(F.OUTPUT_NAMES):
        raise bad("input_names / output_names differ from this code's features")
    if not (content["x_std"] > 0).all() or not (content["y_std"] > 0).all():
        raise bad("x_std and y_std must be positive")
    cfg = content["network"]
    if cfg.get("n_in") != F.N_INPUTS or cfg.get("n_out") != F.N_OUTPUTS:
        raise bad(f"network maps {cfg.get('n_in')} -> {cfg.get('n_out')}, features are "
                  f"{F.N_INPUTS} -> {F.N_OUTPUTS}")
    try:
        net = Ensemble(**cfg)
        net.load_state_dict(content["state_dict"], strict=True)
    except (KeyError, TypeError, RuntimeError, ValueError) as exc:
        raise bad(f"network / state_dict do not match ({exc})") from None
    return net.eval()
