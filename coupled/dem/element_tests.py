"""Pure-DEM element tests on one RVE: drained CTC, CTE and plane-strain PBC.

These are the "open circles" of Fig. 6: the packing's own response under the loading that the
specimen's Gauss points see on average. Lateral stresses are held at the confining pressure by
YADE's cell servo; the axial (z) strain is driven at the rate that gives ``steps_per_strain``
DEM steps per unit strain, the same rate rule as the coupled runs (simDEM.shear3D).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data_schema.invariants import (axial_deviator, axial_strain, deviatoric_stress, mean_stress,
                                    symmetric)

from .rve import RVE, check_diagnostics

PATHS = ("ctc", "cte", "pbc")


@dataclass(frozen=True)
class ElementTest:
    path: str = "ctc"                 # ctc | cte | pbc
    axial_strain: float = 0.05        # final |ε_a| (nominal)
    confining: float = 1.0e5          # Pa, lateral confining pressure
    steps_per_strain: float = 1.0e5   # DEM steps per unit axial strain
    record_every: float = 1.0e-4      # record the state every this much axial strain

    def __post_init__(self):
        if self.path not in PATHS:
            raise ValueError(f"path must be one of {list(PATHS)}, got {self.path!r}")
        if not (0 < self.axial_strain < 0.5):
            raise ValueError(f"strain must be in (0, 0.5), got {self.axial_strain!r}")
        for name in ("confining", "steps_per_strain", "record_every"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")


def run_element_test(rve: RVE, test: ElementTest, diagnostics=(), progress=None) -> dict:
    """Run the test on ``rve`` (modified in place); return the history as arrays.

    Returned arrays (one row per record, compression positive where noted):
    ``axial_strain`` (nominal, compression positive), ``p``, ``q`` (eq. 7),
    ``volumetric_strain`` (−ΔV/V₀; −tr ε to first order, eq. 8), ``deviator``
    (σ_a − σ_r, signed), ``stress`` (3×3, tension positive),
    ``strain`` (3×3, ε = sym(F − I) of the cell, tension positive),
    ``dem_steps`` and any requested diagnostics.
    """
    diagnostics = check_diagnostics(diagnostics)
    sign = 1.0 if test.path == "cte" else -1.0        # z strain sign (tension positive)
    stress_mask = (True, test.path != "pbc", False)   # PBC: y strain held at zero
    goal_strain = (0.0, 0.0, float(np.log(1.0 + sign * test.axial_strain)))
    goal_stress = (-test.confining, -test.confining, 0.0)
    rate = 1.0 / (test.steps_per_strain * rve.dt)
    every = max(1, int(round(test.record_every * test.steps_per_strain)))
    hist: dict[str, list] = {k: [] for k in ("stress", "strain", "volume_ratio", "dem_steps",
                                            *diagnostics)}
    total = [0]

    def record(r: RVE):
        total[0] += every
        s, _ = r.stress_and_tangent()
        f = r.cell_deformation()
        hist["stress"].append(s)
        hist["strain"].append(symmetric(f - np.eye(3)))
        hist["volume_ratio"].append(np.linalg.det(f))
        hist["dem_steps"].append(total[0])
        for k, v in r.diagnostics(diagnostics).items():
            hist[k].append(v)
        if progress is not None:
            progress(abs(f[2, 2] - 1.0) / test.axial_strain)

    total[0] = -every
    record(rve)
    rve.mixed_control(goal_stress, goal_strain, stress_mask, rate, callback=record, every=every)
    out = {k: np.array(v) for k, v in hist.items()}
    stress = out["stress"]
    out["axial_strain"] = axial_strain(out["strain"])
    out["p"] = mean_stress(stress)
    out["q"] = deviatoric_stress(stress)
    out["volumetric_strain"] = 1.0 - out.pop("volume_ratio")  # −ΔV/V₀, the schema's ε_v
    out["deviator"] = axial_deviator(stress)
    return out
