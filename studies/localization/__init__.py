"""The strain-localization campaign (issue 35; docs/localization.md): the scenes of
studies/scenes/localization at 4 x 4 x 8 (and 2 x 2 x 4) elements, one run at a time
(``python -m studies.localization NAME``), the band measured from the ε_q field of the last
output step (3D, and on the x–z and y–z surface planes and the vertical diagonal plane, as
the paper's Fig. 12) with the fit's resolution, the Mohr–Coulomb, Roscoe and Arthur
orientations from the packing's own φ and ψ, and the report's localization section.

One job per module: :mod:`.projection` (the projected time), :mod:`.measure` (the band),
:mod:`.theory` (φ, ψ and the orientations), :mod:`.figures` (the plane contours),
:mod:`.report` (the Markdown section and the findings), :mod:`.study` (run, measure,
archive), ``__main__`` (the command).
"""
from .measure import PLANES, conjugate_bands, fit_line, measure_run, plane_band, slab
from .report import is_localization_run, localization_section
from .theory import angles_from_curves, arthur, mohr_coulomb, orientations, roscoe, sin_psi

__all__ = ["PLANES", "angles_from_curves", "arthur", "conjugate_bands", "fit_line",
           "is_localization_run", "localization_section", "measure_run", "mohr_coulomb",
           "orientations", "plane_band", "roscoe", "sin_psi", "slab"]
