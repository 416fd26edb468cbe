"""``python -m coupled.scene > docs/scenes.md``: the reference page, from the tables."""
from .reference import reference_markdown

print(reference_markdown())
