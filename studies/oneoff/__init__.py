"""Studies run now and then whose answer a page of docs/ holds, kept because they are run
again when what they measure changes: :mod:`.accuracy_vs_time` (what accuracy costs in time,
judged by the ensemble: docs/accuracy_vs_time.md, ``python -m
studies.oneoff.accuracy_vs_time``). Studies that were run once are gone from the tree; the
docs that cite them name the commit that holds them."""
