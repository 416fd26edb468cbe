"""Mesh output: a meshio mesh (``hexahedron27`` cells) of the deformed specimen.

Nodal fields are extended to the 27-node layout by serendipity interpolation, so the file
shows exactly the 20-node solution.  Gauss-point fields go through
:func:`coupled.fem.measures.project_to_nodes` first, or as cell data (element means).
"""
from __future__ import annotations

import numpy as np
import skfem.io.meshio as skmeshio

from .mesh import Specimen


def to_meshio(spec: Specimen, x: np.ndarray | None = None,
              point_data: dict[str, np.ndarray] | None = None,
              cell_data: dict[str, np.ndarray] | None = None):
    """meshio.Mesh on coordinates x (N,3) with nodal point_data (N, ...) and per-element
    cell_data (E, ...)."""
    m = spec.skfem_mesh(x)
    pd = {k: spec.fill_quadratic(np.asarray(v, float)) for k, v in (point_data or {}).items()}
    out = skmeshio.to_meshio(m, point_data=pd or None)
    if cell_data:
        out.cell_data.update({k: [np.asarray(v)] for k, v in cell_data.items()})
    return out


def write_vtk(path, spec: Specimen, x=None, point_data=None, cell_data=None) -> None:
    """Write a .vtu (or any meshio format by extension)."""
    to_meshio(spec, x, point_data, cell_data).write(path)
