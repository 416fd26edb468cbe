"""``python -m studies.bench [NAME [OPTIONS ...] ...]``: the benchmarks (see __init__.py)."""
import sys

from . import main

sys.exit(main())
