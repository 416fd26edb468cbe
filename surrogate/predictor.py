"""The learned Newton matrix at run time: a model file -> D_N per Gauss point, and its guard."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

import data_schema as S

from . import features as F
from .model import newton_matrix
from .modelfile import read_model


@dataclass
class MatrixPrediction:
    """The ensemble mean D_N (n,6,6, Mandel), its spread (n,) (Frobenius norm of the members'
    standard deviation over that of the mean), and whether the inputs are within the
    training range (n,)."""

    matrix: np.ndarray
    spread: np.ndarray
    in_range: np.ndarray


class MatrixPredictor:
    """``matrix(stress, tangent, grad_du)`` -> (D_N (n,3,3,3,3), trusted (n,)).

    Trusted: inputs within the training range (± range_margin of its width) and ensemble
    spread at most spread_threshold. Untrusted rows return the tangent given (a caller
    falls back to its own matrix there)."""

    def __init__(self, content: dict, net, path=None):
        self.content, self.net, self.path = content, net, path
        self.floor = float(content["floor"])
        self.x_mean = content["x_mean"].numpy()
        self.x_std = content["x_std"].numpy()
        lo, hi = content["x_min"].numpy(), content["x_max"].numpy()
        margin = content["range_margin"] * (hi - lo)
        self.lo, self.hi = lo - margin, hi + margin

    @classmethod
    def load(cls, path) -> "MatrixPredictor":
        content, net = read_model(path)
        return cls(content, net, path=str(path))

    @property
    def schema_version(self) -> str:
        return self.content["schema_version"]

    @property
    def data_hash(self) -> str:
        return self.content["data_hash"]

    @property
    def kind(self) -> str:
        """"secant" (a Newton matrix of the corrections) or "response" (a first iterate)."""
        return str(self.content.get("kind", "secant"))

    @property
    def spread_threshold(self) -> float:
        return float(self.content["spread_threshold"])

    @property
    def validation(self) -> dict:
        return self.content["validation"]

    def check_schema(self, version) -> None:
        """ValueError naming both versions if ``version`` has another major than the model's."""
        mine, theirs = S.parse_version(self.schema_version), S.parse_version(version)
        if mine[0] != theirs[0]:
            raise ValueError(f"schema version {version} is not compatible with this "
                             f"model (trained on schema {self.schema_version} data"
                             f"{'' if self.path is None else ', ' + self.path})")

    def details(self, stress, tangent, grad_du) -> MatrixPrediction:
        x, D, h, _ = F.encode_state(stress, tangent, grad_du)
        z = (x - self.x_mean) / self.x_std
        with torch.no_grad():
            out = self.net(torch.from_numpy(z))                        # (K, n, 8)
            Dt, ht = torch.from_numpy(D), torch.from_numpy(h)
            members = newton_matrix(out, Dt.expand(len(out), *Dt.shape),
                                    ht.expand(len(out), *ht.shape), self.floor).numpy()
        mean = members.mean(axis=0)
        spread = (np.linalg.norm(members.std(axis=0), axis=(1, 2))
                  / np.maximum(np.linalg.norm(mean, axis=(1, 2)), 1e-300))
        in_range = ((z >= self.lo) & (z <= self.hi)).all(axis=1)
        return MatrixPrediction(mean, spread, in_range)

    def matrix(self, stress, tangent, grad_du):
        stress, tangent, grad_du = (np.asarray(a, np.float64) for a in (stress, tangent, grad_du))
        n = len(stress)
        ok = (F.mean_pressure(stress) > 0) & \
            (np.linalg.norm(F.to_mandel(grad_du), axis=-1) > 0) & \
            np.isfinite(tangent).reshape(n, -1).all(axis=1)
        out, trusted = tangent.copy(), np.zeros(n, bool)
        if ok.any():
            d = self.details(stress[ok], tangent[ok], grad_du[ok])
            good = d.in_range & (d.spread <= self.spread_threshold)
            idx = np.flatnonzero(ok)[good]
            out[idx] = F.mandel_to_tangent(d.matrix[good])
            trusted[idx] = True
        return out, trusted

    def __repr__(self):
        return (f"MatrixPredictor({self.path!r}, schema {self.schema_version}, data "
                f"{self.data_hash[:12]})")
