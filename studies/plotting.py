"""Figure helpers shared by the studies: matplotlib off-screen, compression positive axes."""
from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from coupled.figures import colorbar, colour_ticks, save_figure  # noqa: E402,F401  (one tick rule for all)


def figure(ncols: int = 1, width: float = 5.0, height: float = 4.0):
    fig, axes = plt.subplots(1, ncols, figsize=(width * ncols, height), squeeze=False)
    return fig, axes[0]


def save(fig, path) -> None:
    fig.tight_layout()
    save_figure(fig, path, dpi=120)
