"""``femxdem report RUN_DIR... --out DIR``: the section-4 report of coupled runs (Figs. 6–14).

Reads run folders made by ``femxdem run`` (``results.nc``, ``scene.toml``, ``summary.json``,
``figures/``, ``checkpoint/``) and writes ``DIR/report.md`` (figures referenced in
``DIR/figures/``), ``DIR/report.html`` (the same, figures embedded) and the PNGs:

1. nominal axial stress against axial strain, one set of axes per loading (CTC, CTE, PBC),
   uniform and weak runs together, the pure-RVE reference as open circles (the study step
   :mod:`studies.report.rve_reference`, cached in ``DIR/rve_reference/<path>/``);
2. per run: the ε_q and rotation contours the run rendered, ε_q statistics of the last output;
3. two Gauss points per run ("inside" = max ε_q, "outside" = min ε_q, away from the platens)
   and their ε_v, q–p and F_a histories;
4. their force chains and contact-normal distribution (eq. 15) from the checkpointed RVE states;
5. the shear-band orientation from a weighted PCA of the top-20 % ε_q points;
6. the paper's numbers beside this project's (:data:`PAPER`);
7. the paper's qualitative findings, each checked with numbers.

One job per module: :mod:`.runs` reads run folders, :mod:`.states` reads RVE states (through
the engine API), :mod:`.analysis` computes, :mod:`.figures` draws, :mod:`.render` writes
Markdown and HTML, :mod:`.paper` holds the paper's numbers and findings, :mod:`.build`
puts the report together. Compression positive throughout (p = −tr σ/3, ε_v = −tr ε;
σ_a nominal, top force / initial top area).
"""
from .analysis import (BAND_PERCENTILE, DIFFUSE_RATIO, ROTATION_RATIO, RunReport, by_path,
                       curve_measures, eps_q_stats, fit_band, pick_points, point_histories,
                       principal_stresses, rotation_contrast)
from .build import REPORT_FILES, analyse, report, write_report
from .figures import band_figure, microstructure_figure, points_figure, stress_strain_figure
from .paper import PAPER, findings, paper_table
from .render import MARK_BEGIN, MARK_END, markdown_to_html, md_table, update_results_md
from .runs import (PATHS, RunData, achieved_void_ratio, checkpoint_step, gauss_coordinates,
                   load_run)
from .states import contact_snapshot

__all__ = ["BAND_PERCENTILE", "DIFFUSE_RATIO", "MARK_BEGIN", "MARK_END", "PAPER", "PATHS",
           "REPORT_FILES", "ROTATION_RATIO", "RunData", "RunReport", "achieved_void_ratio",
           "analyse", "band_figure", "by_path", "checkpoint_step", "contact_snapshot",
           "curve_measures", "eps_q_stats", "findings", "fit_band", "gauss_coordinates",
           "load_run", "markdown_to_html", "md_table", "microstructure_figure", "paper_table",
           "pick_points", "point_histories", "points_figure", "principal_stresses", "report",
           "rotation_contrast", "stress_strain_figure", "update_results_md", "write_report"]
