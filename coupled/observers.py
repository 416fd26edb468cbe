"""What a driver (the Newton solver, the dataset generator) tells the parties watching it.

Observers are passed to the driver when it is made; each receives every event, in order:
``on_iteration`` after every material evaluation (progress), ``on_trial`` with every trial
response and the committed state it started from (the solve log), ``on_commit`` after every
committed (sub)step with the diagnostics of the new committed state. What a round used (the
DEM solves behind it, whether a predictor shaped it) travels in the response itself.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .constitutive import Response


@dataclass(frozen=True)
class TrialEvent:
    step: int                    # committed (sub)steps before this one
    iteration: int               # trial of this (sub)step, failed attempts included (0-based)
    grad_du: np.ndarray          # (n, 3, 3) the increment every point was given
    response: Response
    stress_before: np.ndarray    # (n, 3, 3) the committed state the trial started from
    tangent_before: np.ndarray   # (n, 3, 3, 3, 3)
    gauss_xyz: np.ndarray        # (n, 3) start-of-step coordinates (NaN: no geometry)
    state_before: dict = field(default_factory=dict)   # diagnostics of the committed state


@dataclass(frozen=True)
class CommitEvent:
    step: int                    # the (sub)step just committed (0-based)
    diagnostics: dict            # of the new committed state, (n, ...) arrays


class Observer:
    """No-op base: subclass and override what you watch."""

    def on_iteration(self, info) -> None:
        pass

    def on_trial(self, event: TrialEvent) -> None:
        pass

    def on_commit(self, event: CommitEvent) -> None:
        pass


class Observers(Observer):
    """Several observers as one, called in the order given."""

    def __init__(self, observers=()):
        self.members = [o for o in observers if o is not None]

    def on_iteration(self, info) -> None:
        for o in self.members:
            o.on_iteration(info)

    def on_trial(self, event: TrialEvent) -> None:
        for o in self.members:
            o.on_trial(event)

    def on_commit(self, event: CommitEvent) -> None:
        for o in self.members:
            o.on_commit(event)
