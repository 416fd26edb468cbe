"""The network: an ensemble of K small MLPs held as batched weights (one forward for all)."""
from __future__ import annotations

import math

import torch
from torch import nn

ACTIVATIONS = {"silu": nn.functional.silu, "tanh": torch.tanh, "relu": torch.relu}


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
