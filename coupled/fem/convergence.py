"""When a Newton attempt has converged (mixed into :class:`~coupled.fem.newton.Solver`):
the force / displacement criterion, and the noise-aware rule for a rough material map — the
measured residual noise σ̂, its band, and the re-solve of a tail's best iterate
(docs/fem.md, "Options added for DEM materials")."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from .records import Outcome, TrialState


class Convergence:
    """The convergence tests of the solver (whose attributes these methods use)."""

    def _converged(self, rf, rd, r_abs) -> bool:
        o = self.opt
        f_ok = rf <= o.rtol_force or r_abs <= o.atol_force
        d_ok = rd <= o.rtol_disp
        return {"force": f_ok, "disp": d_ok, "both": f_ok and d_ok, "either": f_ok or d_ok}[o.criterion]

    def _within_noise_band(self, rf: float) -> bool:
        """σ̂ is known and rf <= rtol_force + noise_k·σ̂ (the band, at most
        (1 + noise_cap)·rtol_force)."""
        o = self.opt
        return bool(np.isfinite(self.noise)) and \
            rf <= o.rtol_force + min(o.noise_k * self.noise, o.noise_cap * o.rtol_force)

    def _stalled(self, k, stall, best, best_trial, trial, res, corrections, step, p_end,
                 fh, dh) -> Outcome | None:
        """What a full-rate round's tail says: go on (None), or a noise-band exit (the trial,
        or the tail's best iterate solved again, commits)."""
        o = self.opt
        if o.noise_every and (stall >= o.stagnation or k >= o.max_iter):
            cap = o.rtol_force * (1.0 + o.noise_cap)
            # σ̂ is measured where it decides: none yet, or a stalled tail above its band
            if res.rf <= cap and self._noise_due(step) and not self._within_noise_band(res.rf):
                tail = corrections[-o.stagnation:] or [0.0]
                rel = min(max(o.noise_rel, float(np.median(tail))), 10.0 * o.noise_rel)
                self._measure_noise(trial, res.ref, step, rel)
            if self._within_noise_band(res.rf):
                self.stagnation_exits += 1
                return Outcome(trial, trial.H, fh, ref=res.ref, reason="stagnation")
            if self._within_noise_band(best):
                # the tail left the band it had reached (a correction the rough map did
                # not follow): one round re-solves its best iterate, which then commits
                self.stagnation_exits += 1
                return self._resolve(best_trial, step, p_end, fh, dh)
        return None

    def _resolve(self, tr: TrialState, step, p_end, fh, dh) -> Outcome:
        """Solve an earlier iterate of the attempt again, so that it is the last trial (under
        restore updates its response is bit-identical) and may commit."""
        resp = self.model.trial(tr.H)
        self.trials_total += 1
        res = self._evaluate(tr.H, resp, tr.x, p_end, step, fh, dh, dh[-1])
        return Outcome(replace(tr, geom=res.geom, reaction_full=res.reaction), tr.H, fh,
                        ref=res.ref, reason="stagnation")

    def _pooled_noise(self, last: int = 3) -> float:
        """σ̂ from the last measurements, pooled as variances (one ±δ pair is a single sample
        of the noise: measured, two consecutive steps gave 0.007 and 0.021)."""
        v = np.array([x for _, x in self.noise_history[-last:]])
        return float(np.sqrt(np.mean(v ** 2)))

    def _noise_due(self, step: int) -> bool:
        """No σ̂ yet, or the last one is at least noise_every steps old."""
        o, hist = self.opt, self.noise_history
        return bool(o.noise_every) and (not hist or step - hist[-1][0] >= o.noise_every)

    def _measure_noise(self, tr: TrialState, ref: float, step: int, rel: float) -> None:
        """σ̂ at the tail's increment H: the residuals of H ± δ (δ = rel·max|H| in
        seeded random directions at every point) and of H give the second difference
        R⁺ + R⁻ − 2R⁰, which no tangent predicts (the linear part cancels); for independent
        noise of standard deviation σ per evaluation its norm is √6 σ. Then H is solved once
        more, so that the converged state is the last trial (restore updates: bit-identical)."""
        asm, o = self.asm, self.opt
        H = tr.H
        rng = np.random.default_rng([o.noise_seed, step])
        Z = rng.standard_normal(H.shape)
        Z /= np.abs(Z).reshape(len(Z), -1).max(axis=1)[:, None, None]
        delta = rel * float(np.abs(H).max()) * Z
        geom_t = tr.geom
        f_int = []
        for g in (H + delta, H - delta):
            resp = self.model.trial(g)
            self.trials_total += 1
            self._observe_trial(step, g, resp)
            f_int.append(asm.internal_force(geom_t, resp.stress))
        again = self.model.trial(H)
        self.trials_total += 1
        self._observe_trial(step, H, again)
        f0 = asm.internal_force(geom_t, again.stress)
        second = (f_int[0] + f_int[1] - 2.0 * f0)[asm.free_dofs]
        sigma = float(np.linalg.norm(second)) / (np.sqrt(6.0) * ref) if ref > 0 else 0.0
        self.noise_history.append((step, sigma))
        self.noise = self._pooled_noise()
        # the committed reaction is that of the state that commits (the re-solve)
        tr.reaction_full = f0 - self._external(tr.x, tr.pressure)

