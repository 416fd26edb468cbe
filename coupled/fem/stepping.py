"""The step loop (mixed into :class:`~coupled.fem.newton.Solver`): one load increment at a
time in ``substeps`` equal committed sub-steps, each tried from the committed state and, when
an attempt fails, retried at half the size (step cutting, ``max_cuts``, ``min_step_fraction``);
with ``keep_cut`` the later load steps start at the size a cut reached."""
from __future__ import annotations

import time
from typing import Iterable, Iterator

from .errors import FEMError
from .loading import Increment
from .records import StepRecord


class StepLoop:
    """The solver's drivers (whose attributes and ``_attempt`` / ``_commit`` these use)."""

    def solve_step(self, inc: Increment) -> list[StepRecord]:
        """Apply one increment with automatic step cutting; returns the committed sub-steps."""
        return list(self.iter_step(inc))

    def iter_step(self, inc: Increment) -> Iterator[StepRecord]:
        """As :meth:`solve_step`, yielding each sub-step record as soon as it is committed."""
        o = self.opt
        step = self.step_count + 1
        p_target = self.pressure if inc.pressure is None else float(inc.pressure)
        remaining, size, cuts, substep = 1.0, min(1.0 / o.substeps, self.kept_fraction), 0, 0
        t0 = time.perf_counter()
        while remaining > 1e-12:
            f = min(size, remaining)
            p_end = self.pressure + (f / remaining) * (p_target - self.pressure)
            try:
                tr = self._attempt(f * inc.top_uz, p_end, step, substep, f)
            except FEMError as err:
                self._failed_rounds += self._attempt_rounds
                cuts += 1
                size = 0.5 * f
                if o.keep_cut:   # the committed state (and its checkpoint) carries it on
                    self.kept_fraction = min(self.kept_fraction, size)
                if cuts > o.max_cuts or size < o.min_step_fraction:
                    last = (f"step {self.records[-1].step}" if self.records else "the initial state")
                    strain = -self.top_uz / self.height0 + 0.0
                    err.args = (f"step {step}: {err.args[0]} — gave up after {cuts - 1} cut(s) "
                                f"(sub-step {f:.4g} of the increment); last committed state "
                                f"kept ({last}, axial strain {strain:.4%})",)
                    err.step = step
                    raise err
                continue
            rec = self._commit(tr, step, substep, f, cuts, t0)
            t0 = time.perf_counter()
            remaining -= f
            substep += 1
            if remaining <= 1e-12:
                self.step_count = step
                rec.completes_step = True
            yield rec

    def run_loading(self, increments: Iterable[Increment], on_failure: str = "raise",
                    ) -> Iterator[StepRecord]:
        """Apply the increments in turn, yielding every committed (sub)step record.

        on_failure: ``"raise"`` re-raises a :class:`FEMError` (every committed sub-step has
        been yielded before); ``"stop"`` stores it in ``self.failure`` and ends cleanly.
        """
        for inc in increments:
            try:
                yield from self.iter_step(inc)
            except FEMError as err:
                if on_failure == "stop":
                    self.failure = err
                    return
                raise

