"""RVE states of a run's checkpoint, read through the engine API (:class:`coupled.dem.rve.RVE`).

The only part of the report that loads YADE (in this process: the report renders no VTK).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def contact_snapshot(state_file: Path) -> dict:
    """Contacts, wrapped particle centres, the cell and the fabric (eqs. 14–15) of one saved
    RVE state."""
    from coupled.dem.rve import RVE
    from coupled.dem.homogenization import deviatoric_fabric, fabric_anisotropy, fabric_tensor
    rve = RVE(state_file)
    try:
        c = rve.contacts()
        h = rve.cell
        pos = rve.positions()
    finally:
        rve.close()
    # periodic cell: particles drift out of it; wrap them back for the drawing
    frac = np.linalg.solve(h, pos.T).T
    pos = (frac - np.floor(frac)) @ h.T
    phi = fabric_tensor(c.normal)
    return {"branch": c.branch, "normal": c.normal, "fn": np.linalg.norm(c.normal_force, axis=1),
            "ids": c.ids, "pos": pos, "cell": h, "fabric": phi, "a": deviatoric_fabric(phi),
            "F_a": float(fabric_anisotropy(phi)), "n_contacts": len(c)}


def point_snapshots(run, points: dict) -> tuple[dict, list[str]]:
    """The checkpointed states of the tracked points ``points`` ({"inside": gp, …}):
    ({which: snapshot}, [missing-file notes])."""
    from coupled.pool import state_file
    snaps, missing = {}, []
    for which in ("inside", "outside"):
        f = state_file(run.dir / "checkpoint" / "rves", points[which])
        if f.exists():
            snaps[which] = contact_snapshot(f)
        else:
            missing.append(f"{which}: `{f}`")
    return snaps, missing
