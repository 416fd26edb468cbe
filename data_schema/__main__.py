"""``python -m data_schema FILE...``: the validator (same as ``femxdem validate``)."""
import sys

from .validate import main_validate

sys.exit(main_validate(sys.argv[1:]))
