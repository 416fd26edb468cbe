"""The FEM's recoverable failures: each leaves the committed state intact and makes the step
driver (coupled.fem.newton.Solver.iter_step) retry the increment at half size."""
from __future__ import annotations

import numpy as np


class FEMError(RuntimeError):
    """Base of the FEM's recoverable failures (the committed state is always intact)."""


class ElementInversion(FEMError):
    """det J ≤ 0 at a Gauss point (inverted) or a per-element Jacobian ratio min/max det J
    below ``min_jacobian_ratio`` (badly distorted).  ``value`` is the smallest volume ratio
    det F = det J / det J_ref (inverted) or the smallest Jacobian ratio (distorted)."""

    def __init__(self, elements, value, inverted=True, n_qp=8):
        self.elements = np.asarray(elements)
        self.value = float(value)
        self.inverted = inverted
        what = ("inverted (det J <= 0), min det F %.3g" % self.value if inverted
                else "badly distorted, min Jacobian ratio %.3g" % self.value)
        shown = ", ".join(map(str, self.elements[:10])) + (" ..." if self.elements.size > 10 else "")
        super().__init__(f"{self.elements.size} element(s) {what}: elements [{shown}] "
                         f"(Gauss points e*{n_qp}+q)")


class NonFiniteResponse(FEMError):
    """The material returned NaN/inf stress or tangent."""

    def __init__(self, gauss_points, n_qp=8):
        self.gauss_points = np.asarray(gauss_points)
        g = self.gauss_points[:10]
        shown = ", ".join(f"{i} (element {i // n_qp}, point {i % n_qp})" for i in g)
        more = " ..." if self.gauss_points.size > 10 else ""
        super().__init__(f"non-finite stress/tangent at {self.gauss_points.size} Gauss "
                         f"point(s): {shown}{more}")


class NotConverged(FEMError):
    def __init__(self, history, reason="maximum iterations reached"):
        self.history = list(history)
        last = f"{self.history[-1]:.3e}" if self.history else "n/a"
        super().__init__(f"Newton did not converge ({reason}); last relative force "
                         f"residual {last}")


class LinearSolverError(FEMError):
    """Singular or failed linear solve of the tangent system."""

