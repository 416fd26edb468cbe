"""Kept for compatibility: the public names of ``coupled.dem`` as they were before the split
(issue 11). New code imports from the modules themselves:

- :mod:`.yade_session`: YADE's import and scenes (the only module that touches ``Omega``);
- :mod:`.rve`: :class:`RVE`, :class:`SolveResult`, :data:`DIAGNOSTICS`;
- :mod:`.increment`: :func:`steps_for_increment`, :func:`matrix_root_increment`;
- :mod:`.consolidation`: :func:`consolidate`, :class:`ConsolidationResult`;
- :mod:`.contact_model`: :class:`ContactModel`.
"""
from .consolidation import ConsolidationResult, consolidate  # noqa: F401
from .contact_model import ContactModel  # noqa: F401
from .increment import matrix_root_increment, steps_for_increment  # noqa: F401
from .rve import DIAGNOSTICS, RVE, SolveResult, check_diagnostics  # noqa: F401
