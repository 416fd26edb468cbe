"""The load schedule: one load step is an :class:`Increment` of the top platen (and the
confining pressure at its end); :func:`load_schedule` and :func:`axial_loading` give a run's
steps (uniform, graded or listed) from the scene's [loading]."""
from __future__ import annotations

import math
from dataclasses import dataclass


# ---- data ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Increment:
    """One load step: platen displacement increment and end-of-step confining pressure.

    top_uz: increment of the top platen's vertical displacement, m (negative compresses).
    pressure: confining pressure at the end of the step, Pa, compression positive
              (None = unchanged); within sub-steps it varies linearly.
    """

    top_uz: float = 0.0
    pressure: float | None = None


def _schedule(axial_strain: float, n_steps: int, first_step: float = 0.0,
              growth: float = 2.0, targets=None) -> tuple[list[float], float, int]:
    """The load steps as (graded or listed |ε_a| steps, the strain left, uniform steps that
    share it): :func:`load_schedule` and :func:`axial_loading` both read it (one schedule)."""
    a, n = abs(float(axial_strain)), int(n_steps)
    if targets:
        t = [0.0, *map(float, targets[:-1]), a]   # the last target is the final strain itself
        return [y - x for x, y in zip(t, t[1:])], 0.0, 0
    uniform, done, prefix = a / n, 0.0, []
    s = float(first_step)
    while 0 < s < uniform and done + s < a:   # graded: first_step, ×growth, ... below uniform
        prefix.append(s)
        done += s
        s *= float(growth)
    if not prefix:
        return [], a, n
    # the rest in equal steps no larger than the uniform one (the tolerance keeps
    # round-off from adding a step: 3.0000000001 uniform steps are 3)
    rest = a - done
    return prefix, rest, max(1, math.ceil(rest / uniform * (1 - 1e-9)))


def load_schedule(axial_strain: float, n_steps: int, first_step: float = 0.0,
                  growth: float = 2.0, targets=None) -> list[float]:
    """The |ε_a| increment of every load step, summing to |axial_strain|:

    * uniform (``first_step = 0``, no ``targets``): ``n_steps`` steps of u = |axial_strain| / n_steps;
    * graded (``first_step > 0``, < u): first_step, first_step·growth, first_step·growth², …
      while below u (and the strain not reached), then the strain left in
      ⌈left / u⌉ equal steps (each <= u, so the run ends exactly at axial_strain);
    * listed (``targets``: increasing |ε_a| at the end of each step, the last = axial_strain):
      their differences (``n_steps``, first_step and growth unused).

    A pure function of the scene's [loading]: a resumed run gets the same steps."""
    prefix, rest, m = _schedule(axial_strain, n_steps, first_step, growth, targets)
    return prefix + [rest / m] * m if m else prefix


def axial_loading(height: float, axial_strain: float, n_steps: int,
                  pressure: float | None = None, first_step: float = 0.0, growth: float = 2.0,
                  targets=None) -> list[Increment]:
    """The increments of :func:`load_schedule` to a nominal axial strain (compression
    positive: +0.1 is CTC to 10 %, −0.1 is CTE), at constant confining ``pressure``.
    The uniform steps' platen increment is −axial_strain·height/n as it always was (a
    uniform scene's increments are bit-identical to those before graded steps existed)."""
    prefix, rest, m = _schedule(axial_strain, n_steps, first_step, growth, targets)
    sign, h = math.copysign(1.0, float(axial_strain)), float(height)
    incs = [Increment(-sign * s * h, pressure) for s in prefix]
    return incs + [Increment(-sign * rest * h / m, pressure) for _ in range(m)]
