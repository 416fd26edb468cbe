"""The reference as a distribution: a perturbed ensemble of pure runs, and a verdict on a
candidate with measured error rates (docs/ensemble.md).

Past the peak the path of a coupled FEM×DEM run is chaotic: equally valid runs of the
reference scheme differ by several % of the peak. So a candidate (a faster scheme, a warm
start) is judged against an **ensemble**: K pure reference runs (``rve.update = "restore"``)
of the scene that differ only by a seeded perturbation that cannot matter physically: every
load step's first Newton iterate × (1 + 1e-3·ξ) per free DOF (ξ standard normal, seeded by
the member's number k; member 0 is the scene itself). The first iterate is free — only the
straight DEM solve at the converged increment commits — but a perturbed start ends Newton
elsewhere inside its tolerance (the numerical scatter, before the peak) and the DEM's chaos
grows any difference after it (measured per step: :func:`divergence`). As ICON's probtest and
CESM's ensemble consistency test do for weather and climate codes.

Quantities of interest (compression positive, as the paper): the σ_a and ε_v curves at the
load-step ends, before and after the ensemble's peak; the peak σ_a, the strain at the peak,
the post-peak mean σ_a; the ε_q field at the last step (pointwise RMS) and its max, the band
angle and band width (studies/report/analysis.fit_band). Each is a **deviation** of a run from
the ensemble mean: a signed scalar, or the RMS of a curve's or field's pointwise deviation.

The verdict, per quantity: the members' leave-one-out deviations d_i (member i from the mean
of the others) estimate the path scatter σ̂ (σ̂² = mean d_i² / (1 + 1/(K−1))); a run
exchangeable with the members deviates from the K-member mean with variance σ²(1 + 1/K), so
its tolerance is the prediction bound ``T = t_{K−1, 1−α/2} · σ̂ · √(1 + 1/K)`` (Student's t,
α = 0.01). Quantised quantities add their resolution (the strain at the peak: a step's
strain, Δ²/12). A candidate passes when every |deviation| ≤ T; its distance is |dev|/T, and the
verdict names the worst. A quantity whose members do not diverge (σ̂ below 1e-6 of its scale)
makes the ensemble degenerate: refused, never used as a zero band.

One job per module: :mod:`.members` runs, archives and seeds the runs; :mod:`.quantities`
reads a run (its quantities of interest and its cost); :mod:`.tolerance` measures the
ensemble (means, deviations, σ̂ and T); :mod:`.verdict` judges a run against it;
:mod:`.tables` writes the report's lines; :mod:`.candidates` holds the tables of runs a study
may judge, :mod:`.campaign` runs one (``femxdem ensemble``). Beside them: :mod:`.compare`
(``femxdem compare``), :mod:`.paired` (a setting judged by pairs: ``python -m
studies.ensemble.paired``) and :mod:`.band` (the retired band that ``compare --band`` reads).
"""
from .campaign import study, study_overrides
from .candidates import CHECKS, POWER, VARIANTS
from .members import (PERTURBATION, RECORD, archive_run, finished, first_steps, member_name,
                      member_overrides, run_members, run_one, same_scene, seed_from_archive)
from .quantities import (BY_NAME, COMPLETED, LOG_WORK, QUANTITIES, Quantity, RunQuantities,
                         band_geometry, log_work, median_range, read_quantities, run_cost,
                         solve_equivalents_of_log)
from .tables import (cost_lines, divergence_line, ratio_text, report_lines, tolerance_table,
                     verdict_table)
from .tolerance import (ALPHA, BAND_STEP, DEGENERATE, MIN_MEMBERS, DegenerateEnsemble,
                        Ensemble, Reference, Tolerance, deviations, divergence, reference_of,
                        resolution, to_json, tolerances)
from .verdict import Verdict, cost_ratio, judge, judge_against, judge_quantities, leave_one_out

# the names of the one-module ensemble.py, for code written against it (studies.convergence)
_finished, _same_scene, _log_work, _json = finished, same_scene, log_work, to_json

__all__ = ["ALPHA", "BAND_STEP", "BY_NAME", "CHECKS", "COMPLETED", "DEGENERATE", "LOG_WORK",
           "MIN_MEMBERS", "PERTURBATION", "POWER", "QUANTITIES", "RECORD", "VARIANTS",
           "DegenerateEnsemble", "Ensemble", "Quantity", "Reference", "RunQuantities",
           "Tolerance", "Verdict", "archive_run", "band_geometry", "cost_lines", "cost_ratio",
           "deviations", "divergence", "divergence_line", "finished", "first_steps", "judge",
           "judge_against", "judge_quantities", "leave_one_out", "log_work", "median_range",
           "member_name", "member_overrides", "ratio_text", "read_quantities", "reference_of",
           "report_lines", "resolution", "run_cost", "run_members", "run_one", "same_scene",
           "seed_from_archive", "solve_equivalents_of_log", "study", "study_overrides",
           "to_json", "tolerance_table", "tolerances", "verdict_table"]
