"""What the tests read of an RVE's YADE scene beyond the RVE's own API: YADE's homogenization
as YADE returns it, and the engines and functors the scene runs."""
from __future__ import annotations

import numpy as np

from coupled.dem.rve import RVE
from coupled.dem.yade_session import array3, array6


def love_stress_yade(rve: RVE) -> np.ndarray:
    """YADE's own homogenized stress (``utils.getStress``, eq. 6), not symmetrized."""
    return array3(rve.scene.utils.getStress())


def yade_stress_and_tangent_raw(rve: RVE) -> tuple[np.ndarray, np.ndarray]:
    """YADE's ``getStressAndTangent`` output as returned: 3×3 stress and 6×6 upper triangle."""
    s, t6 = rve.scene.utils.getStressAndTangent(symmetry=True)
    return array3(s), array6(t6)


def engine_names(rve: RVE) -> list[str]:
    """Class names of the scene's engines (to check that only requested physics runs)."""
    return [type(e).__name__ for e in rve.scene.engines]


def contact_functors(rve: RVE) -> list[str]:
    """Class names of the geometry, physics and law functors of the contact loop."""
    loop = next(e for e in rve.scene.engines if type(e).__name__ == "InteractionLoop")
    return [type(f).__name__ for d in (loop.geomDispatcher, loop.physDispatcher,
                                       loop.lawDispatcher) for f in d.functors]
