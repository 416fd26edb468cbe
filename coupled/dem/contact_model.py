"""The contact and integration parameters of every particle (Guo & Zhao 2016, Table 1)."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ContactModel:
    """Table 1: k_n = E_c r*, k_t = ν_c k_n (eq. 10), Coulomb friction tan φ (eq. 12), local
    damping α (eq. 13), dt = safety × YADE's P-wave estimate.

    Checked here: only what physics demands (finite; > 0 or ≥ 0), so that no value the scene
    accepts is refused here. Bounds: coupled.scene (the one place of the allowed ranges).
    """

    young: float = 6.0e8        # E_c, Pa (k_n = E_c r*)
    poisson: float = 0.8        # ν_c = k_t / k_n
    friction: float = 0.5       # φ, rad
    density: float = 2.65e5     # ρ_p, kg/m³ (scaled ×100 as in the paper)
    damping: float = 0.1        # α, local damping
    timestep_safety: float = 0.5  # dt = safety × P-wave critical step
    # rolling resistance (not in the paper; effects.rolling_resistance): the rolling moment
    # is elastic with k_r = α_r k_s r₁r₂ up to η_r |f_n| r̄ (YADE's CohFrictMat moment law);
    # η_r = 0 keeps the paper's Cundall–Strack law and its engines
    rolling_friction: float = 0.0   # η_r
    rolling_stiffness: float = 1.0  # α_r

    def __post_init__(self):
        for name, value in (("rve.young", self.young), ("rve.density", self.density),
                            ("rve.timestep_safety", self.timestep_safety),
                            ("effects.rolling_stiffness", self.rolling_stiffness)):
            _check(name, value, strictly_positive=True)
        for name, value in (("rve.poisson", self.poisson), ("rve.friction", self.friction),
                            ("rve.damping", self.damping),
                            ("effects.rolling_resistance", self.rolling_friction)):
            _check(name, value, strictly_positive=False)

    @property
    def rolling(self) -> bool:
        return self.rolling_friction > 0.0

    def key_fields(self) -> dict:
        """The fields that name a packing (rolling ones only when on: older caches stay valid)."""
        d = dataclasses.asdict(self)
        if not self.rolling:
            d.pop("rolling_friction")
            d.pop("rolling_stiffness")
        return d


def _check(name: str, value, strictly_positive: bool) -> None:
    ok = isinstance(value, (int, float)) and math.isfinite(value) and \
        (value > 0 if strictly_positive else value >= 0)
    if not ok:
        raise ValueError(f"{name} must be a finite number {'>' if strictly_positive else '>='} 0, "
                         f"got {value!r}")
