"""The network and the structure of its Newton matrix.

:class:`Ensemble`: K small MLPs held as batched weights (one forward for all members).
:func:`newton_matrix`: what a member's 8 outputs mean — a positive-definite softening of
rank ≤ 2 of the eq. 9 tangent,

    D_N = D − γ₁ (D h)(D h)ᵀ / (hᵀ D h) − γ₂ (D g)(D g)ᵀ / (gᵀ D g),   γᵣ ∈ [0, 1 − floor],

in Mandel 6×6 form, with h the point's current increment and g a learned direction made
D-orthogonal to h. Since the two directions are D-orthogonal, the eigenvalues of D_N
relative to D are 1 − γ₁, 1 − γ₂ and 1: D_N is never softer than ``floor``·D nor stiffer
than D, whatever the network says (an untrained or wrong model can cost Newton rounds, not
a singular matrix).
"""
from __future__ import annotations

import math

import torch
from torch import nn

ACTIVATIONS = {"silu": nn.functional.silu, "tanh": torch.tanh, "relu": torch.relu}
N_OUTPUTS = 8
"""γ₁, γ₂ (through a sigmoid) and the direction g (6 Mandel components)."""


class Ensemble(nn.Module):
    """K independent MLPs ``n_in -> hidden... -> n_out``; member k initialized from seed
    ``seed * 1000 + k``. ``forward(x)``: x (n, n_in) or (K, n, n_in) -> (K, n, n_out).

    The members share no parameter, and Adam is elementwise, so training the sum of the
    members' losses trains each member independently.
    """

    def __init__(self, n_in: int, n_out: int, members: int = 5, hidden=(64, 64),
                 activation: str = "silu", seed: int = 0):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, "
                             f"got {activation!r}")
        self.members, self.activation = int(members), activation
        self.sizes = (int(n_in), *map(int, hidden), int(n_out))
        self.weights, self.biases = nn.ParameterList(), nn.ParameterList()
        for a, b in zip(self.sizes[:-1], self.sizes[1:]):
            self.weights.append(nn.Parameter(torch.empty(self.members, a, b)))
            self.biases.append(nn.Parameter(torch.empty(self.members, 1, b)))
        with torch.no_grad():
            for k in range(self.members):
                g = torch.Generator().manual_seed(int(seed) * 1000 + k)
                for w, bias in zip(self.weights, self.biases):
                    bound = 1.0 / math.sqrt(w.shape[1])  # PyTorch's nn.Linear default
                    w[k].uniform_(-bound, bound, generator=g)
                    bias[k].uniform_(-bound, bound, generator=g)

    def config(self) -> dict:
        """What rebuilds this network (with its state dict)."""
        return {"n_in": self.sizes[0], "n_out": self.sizes[-1], "members": self.members,
                "hidden": list(self.sizes[1:-1]), "activation": self.activation}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.members, -1, -1)
        act = ACTIVATIONS[self.activation]
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = act(x)
        return x


def _rank_one(D: torch.Tensor, v: torch.Tensor):
    """(D v)(D v)ᵀ / (vᵀ D v) for batched D (..., 6, 6) and v (..., 6)."""
    Dv = torch.einsum("...ij,...j->...i", D, v)
    vDv = (v * Dv).sum(-1).clamp_min(torch.finfo(D.dtype).tiny)
    return Dv[..., :, None] * Dv[..., None, :] / vDv[..., None, None]


def newton_matrix(out: torch.Tensor, D: torch.Tensor, h: torch.Tensor, floor: float):
    """D_N (..., 6, 6) from a member's outputs ``out`` (..., 8), the Mandel tangent D
    (..., 6, 6) and increment h (..., 6); see the module docstring."""
    gamma = (1.0 - floor) * torch.sigmoid(out[..., :2])
    g = out[..., 2:]
    Dh = torch.einsum("...ij,...j->...i", D, h)
    hDh = (h * Dh).sum(-1, keepdim=True).clamp_min(torch.finfo(D.dtype).tiny)
    g = g - ((g * Dh).sum(-1, keepdim=True) / hDh) * h     # D-orthogonal to h
    return (D - gamma[..., 0, None, None] * _rank_one(D, h)
            - gamma[..., 1, None, None] * _rank_one(D, g))
