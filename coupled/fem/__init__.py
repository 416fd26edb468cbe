"""FEM core: 20-node hexahedral specimens, boundary conditions, updated-Lagrangian Newton.

See docs/fem.md.  Modules: ``mesh`` (specimens), ``element`` (reference element and
geometry kernels), ``materials`` (analytic verification materials), ``boundary`` (section 4
boundary conditions), ``assembly`` (eqs. 2–5, vectorized), ``newton`` (incremental
Newton–Raphson with step cutting), ``measures`` (eqs. 7–8, axial measures, nodal
projection), ``output`` (meshio/VTK).
"""
from .boundary import BoundaryConditions, platen_bc, prescribed_bc
from .element import HexS2Rule
from .materials import LinearElastic, PressureDependentElastic
from .measures import (axial_strain, deviatoric_strain, deviatoric_stress, mean_stress,
                       nominal_axial_stress, project_to_nodes, volumetric_strain)
from .mesh import Specimen, cube_mesh, cylinder_mesh, perturb_interior
from .newton import (ElementInversion, FEMError, Increment, IterationInfo, LinearSolverError,
                     NonFiniteResponse, NotConverged, Solver, SolverOptions, StepRecord,
                     axial_loading, load_schedule)

__all__ = [
    "BoundaryConditions", "platen_bc", "prescribed_bc", "HexS2Rule", "LinearElastic",
    "PressureDependentElastic", "axial_strain", "deviatoric_strain", "deviatoric_stress",
    "mean_stress", "nominal_axial_stress", "project_to_nodes", "volumetric_strain",
    "Specimen", "cube_mesh", "cylinder_mesh", "perturb_interior", "ElementInversion",
    "FEMError", "Increment", "IterationInfo", "LinearSolverError", "NonFiniteResponse",
    "NotConverged", "Solver", "SolverOptions", "StepRecord", "axial_loading",
    "load_schedule",
]
