"""The warm-start predictor: a trained model file -> stress, tangent and a trust flag."""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch

import data_schema as S

from . import features as F
from .model import Ensemble
from .modelfile import check_model, read_model

CHUNK_ROWS = 65536


@dataclass(frozen=True)
class Prediction:
    """Everything :meth:`Predictor.predict` decides from, per row."""

    stress: np.ndarray     # (n, 3, 3) Pa, exactly symmetric
    tangent: np.ndarray    # (n, 3, 3, 3, 3) Pa, exactly major and minor symmetric
    trusted: np.ndarray    # (n,) bool: in_range and spread <= threshold
    in_range: np.ndarray   # (n,) bool: valid and every standardized input within range
    spread: np.ndarray     # (n,) ensemble spread (standardized output units)
    valid: np.ndarray      # (n,) bool: finite inputs, p_before > 0, sym ∇Δu != 0


class Predictor:
    """``Predictor.load("MODEL.pt").predict(stress_before, tangent_before, grad_du)``.

    Arithmetic: features and reconstruction in float64, the network in float32.
    Untrusted rows still get a prediction (rows that cannot be scaled, p_before <= 0,
    sym ∇Δu = 0 or non-finite inputs, get the baseline D_before : ∇Δu + spin); the caller
    runs the DEM for them.
    """

    def __init__(self, content: dict, net: Ensemble | None = None, path=None):
        self.content = content
        self.net = check_model(content, path or "model") if net is None else net.eval()
        self.path = None if path is None else os.fspath(path)
        f64 = lambda k: content[k].detach().cpu().numpy().astype(np.float64)  # noqa: E731
        self._x_mean, self._x_std = f64("x_mean"), f64("x_std")
        self._y_mean, self._y_std = f64("y_mean"), f64("y_std")
        width = f64("x_max") - f64("x_min")
        margin = float(content["range_margin"]) * width
        self._lo, self._hi = f64("x_min") - margin, f64("x_max") + margin

    @classmethod
    def load(cls, path) -> "Predictor":
        """Read and check a model file; ValueError if it is malformed or was trained on data
        of another schema major than this code's."""
        content, net = read_model(path)
        pred = cls(content, net, path)
        pred.check_schema(S.SCHEMA_VERSION)
        return pred

    # -- provenance
    @property
    def schema_version(self) -> str:
        """Data schema version of the training files."""
        return self.content["schema_version"]

    @property
    def data_hash(self) -> str:
        """sha256 of the training rows."""
        return self.content["data_hash"]

    @property
    def spread_threshold(self) -> float:
        return float(self.content["spread_threshold"])

    @property
    def validation(self) -> dict:
        """Validation errors recorded at training time."""
        return self.content["validation"]

    def check_schema(self, version) -> None:
        """ValueError naming both versions if ``version`` has another major than the model's."""
        mine, theirs = S.parse_version(self.schema_version), S.parse_version(version)
        if mine[0] != theirs[0]:
            raise ValueError(f"schema version {version} is not compatible with this "
                             f"surrogate model (trained on schema {self.schema_version} data"
                             f"{'' if self.path is None else ', ' + self.path})")

    # -- prediction
    def predict(self, stress_before, tangent_before, grad_du):
        """(stress (n,3,3), tangent (n,3,3,3,3), trusted (n,) bool) after the increments."""
        r = self.predict_details(stress_before, tangent_before, grad_du)
        return r.stress, r.tangent, r.trusted

    def predict_details(self, stress_before, tangent_before, grad_du) -> Prediction:
        """:meth:`predict` with the guard's parts (range, spread, validity)."""
        x, valid = F.encode_inputs(stress_before, tangent_before, grad_du)
        z = (x - self._x_mean) / self._x_std
        in_range = valid & ((z >= self._lo) & (z <= self._hi)).all(axis=1)
        mean, spread = self._ensemble(z)
        y = mean * self._y_std + self._y_mean
        y[~valid] = 0.0
        stress, tangent = F.decode_outputs(y, stress_before, tangent_before, grad_du)
        spread = np.where(valid, spread, np.inf)
        trusted = in_range & (spread <= self.spread_threshold)
        return Prediction(stress, tangent, trusted, in_range, spread, valid)

    def _ensemble(self, z: np.ndarray):
        """Ensemble mean (n, 27) and spread (n,) in standardized output units.

        spread = max(RMS over the 6 stress outputs, RMS over the 21 tangent outputs) of the
        members' standard deviation.
        """
        means, spreads = [], []
        with torch.no_grad():
            for i in range(0, max(len(z), 1), CHUNK_ROWS):
                out = self.net(torch.from_numpy(z[i:i + CHUNK_ROWS]).float()).double()
                mean = out.mean(dim=0)
                var = (out - mean).pow(2).mean(dim=0)        # members' variance
                spreads.append(torch.maximum(var[:, :F.N_STRESS].mean(dim=1),
                                             var[:, F.N_STRESS:].mean(dim=1)).sqrt().numpy())
                means.append(mean.numpy())
        return np.concatenate(means), np.concatenate(spreads)

    def __repr__(self):
        t = self.content["training"]
        return (f"Predictor({self.path or 'in memory'}: {self.net.members} members, "
                f"schema {self.schema_version}, data {self.data_hash[:12]}, "
                f"{t.get('rows_train', '?')} training rows)")

