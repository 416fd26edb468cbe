"""The candidates a study judges beside its kept-out members, by table (``femxdem ensemble
--checks``, ``--power``, ``--variants``): each a name and what it changes of the scene."""
from __future__ import annotations

CHECKS = {
    # path variants that should not matter: judged as candidates (exchangeability), never
    # members; a FAIL among them is a false fail of the verdict
    "predictor-tangent": lambda sc: {"solver.predictor": "tangent"
                                     if sc.solver.predictor != "tangent" else "extrapolate"},
    "rtol_force-x29of30": lambda sc: {"solver.rtol_force": sc.solver.rtol_force * 29 / 30},
    "anderson-1": lambda sc: {"solver.anderson": sc.solver.anderson - 1
                              if sc.solver.anderson > 1 else 2},
    "serialized": lambda sc: {"parallel.transport": "serialized"},
}
POWER = {
    # physics changes the verdict must fail, smallest first (the packing stays the same:
    # rve.pressure, not loading.confining, sets its consolidation), and the incremental
    # scheme's known bias
    "confining-1%": lambda sc: {"loading.confining": sc.loading.confining * 0.99},
    "confining-2%": lambda sc: {"loading.confining": sc.loading.confining * 0.98},
    "confining-3%": lambda sc: {"loading.confining": sc.loading.confining * 0.97},
    "confining-5%": lambda sc: {"loading.confining": sc.loading.confining * 0.95},
    "incremental": lambda sc: {"rve.update": "incremental"},
}


VARIANTS = {
    # what the project built to be cheaper than the reference solver: re-judged unchanged
    "rtol_force-0.1": lambda sc: {"solver.rtol_force": 0.1},
    "rtol_force-0.05": lambda sc: {"solver.rtol_force": 0.05},
    # (secant-iterate, noise-aware and secant-iterate+noise were judged and their keys
    # retired on 2026-12-24: coupled.scene.RETIRED; their archived runs are text in the
    # reports that judged them)
    # every load step in two committed halves: a restore round's DEM steps scale with the
    # increment, and a smaller increment needs fewer rounds (the bench members' cut steps: 3-4
    # rounds per half against 6-12 per whole step)
    "substeps-2": lambda sc: {"solver.substeps": 2 * sc.solver.substeps},
    # a cut's sub-step size kept for the later load steps: the same committed sub-steps
    # after a cut, without the failed attempts at the whole step
    "keep-cut": lambda sc: {"solver.keep_cut": True},
}
