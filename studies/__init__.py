"""femxdem's command line and studies, one package per job.

- ``cli.py``: the ``femxdem`` command (it parses and calls);
- ``ensemble/``: the verdict — the perturbed ensemble of the reference, its tolerances, the
  judging of a candidate (``femxdem ensemble``, ``femxdem compare``), paired runs;
- ``report/``: the section-4 report (``femxdem report``), the pure-RVE element test
  (``femxdem rve-test``) and references, the section-4 study;
- ``convergence/``: the refinement study of the reference's numerical knobs;
- ``bench/``: the benchmarks (``python -m studies.bench``);
- ``oneoff/``: studies run again when what they measure changes (docs/ holds their answers).

Data folders: ``scenes/``, ``datasets/`` (dataset specs), ``refinement/`` (refinement study
specs and archive), ``ensembles/`` (committed ensemble archives).
"""
