"""The Newton and step-control options of :class:`~coupled.fem.newton.Solver`: one source of
the [solver] defaults (coupled/scene/keys.py reads them from here)."""
from __future__ import annotations

from dataclasses import dataclass

from .linear import KINDS as LINEAR_KINDS

PREDICTORS = ("extrapolate", "tangent")

@dataclass
class SolverOptions:
    """Newton and step-control options. The defaults of the options a scene sets ([solver]
    keys) are the scene's: coupled/scene/keys.py reads them from here, so there is one source
    (they suit a noisy DEM material; analytic verification passes its own)."""

    rtol_force: float = 3e-2      # ||R_free|| / max(||reaction||, ||f_ext||): the criterion
    atol_force: float = 0.0       # N, absolute alternative
    max_iter: int = 12
    max_cuts: int = 4
    # equal committed sub-steps a load step is applied in (cuts halve a sub-step further): a
    # restore round's DEM steps scale with its increment, and a smaller increment's first
    # iterate is closer, so fewer rounds reach the tolerance
    substeps: int = 1
    # a cut's sub-step size kept for the rest of the run (automatic incrementation, as
    # implicit FE codes do, without growing back): a load step after a cut starts at the
    # sub-step fraction the cut reached instead of failing at the whole step first. After
    # the default scene's peak every load step from 2.6 % on failed whole and was then done
    # in two halves (96 of 268 Newton rounds in failed attempts); the committed halves are
    # the same, only the failed attempts go. The default by the ensembles (docs/scenes.md,
    # [solver]); runs stored before it lack the key and ran without it
    # (coupled.scene.CHANGED_DEFAULTS)
    keep_cut: bool = True
    min_step_fraction: float = 1.0 / 64
    updated_geometry: bool = True
    pressure_stiffness: bool = True   # follower-load stiffness in the Newton matrix
    min_jacobian_ratio: float = 0.02  # per element min/max det J at Gauss points
    divergence: float = 1e6       # stop an attempt when the relative residual exceeds this
    # auto | splu (direct) | bicgstab | cg (Jacobi-preconditioned) | lu-reuse | amg
    # (coupled/fem/linear.py). auto: splu up to splu_max_dofs free DOFs; lu-reuse up to
    # direct_max_dofs (the attempt's first factorization preconditions GMRES at its later
    # iterations: measured at the paper's 1024 elements 1.9 s per factorization, 0.22 s per
    # later solve, against 1.9 s per SuperLU and 0.9 s per Jacobi-BiCGSTAB solve —
    # docs/results_projection.md); bicgstab above
    linear_solver: str = "auto"
    splu_max_dofs: int = 5000
    direct_max_dofs: int = 20000
    iterative_rtol: float = 1e-10
    # Anderson acceleration of the Newton steps (depth m; 0 = plain Newton). The RVE tangent
    # (eq. 9) is the contacts' elastic stiffness, far stiffer than a yielding packing, so plain
    # iterations contract only linearly; mixing the last m steps restores fast convergence.
    anderson: int = 4
    # first iterate of a step: "tangent" solves K_n δ = R_n with the committed tangent;
    # "extrapolate" scales the previous step's converged Δu to this step's platen increment
    # (monotonic loading: the pattern of the last step is a far better guess than the
    # elastic tangent of a yielding material), falling back to "tangent" at the first step
    predictor: str = "extrapolate"
    # an ensemble member's perturbation (studies/ensemble.py): every free DOF of a step's
    # first iterate scaled by 1 + perturbation·ξ, ξ standard normal seeded by
    # (perturbation_seed, step, sub-step); 0: none. The first iterate is free (only the
    # converged increment's straight DEM solve commits), so this changes no physics
    perturbation: float = 0.0
    perturbation_seed: int = 0
    # Newton-matrix regularization: add this fraction of the isotropic part of the initial
    # mean tangent to every Gauss point's tangent in K (never to the stress, so converged
    # states are unchanged). An RVE that loses its contacts (extension at low mean stress)
    # has a near-zero eq. 9 tangent: without a floor K turns singular and the step fails
    tangent_floor: float = 0.0
    # bounded Newton iterates (a trust region on the iterate's size, as SNES's newtontr): a
    # correction that would take any Gauss point's |∇Δu| component beyond iterate_bound ×
    # the step's own size (the larger of the attempt's first iterate's max|∇Δu| and the
    # nominal platen strain of the (sub)step) is scaled back onto that bound, and the bound
    # doubles for the rest of the attempt each time it acts, so that a large increment a
    # step truly needs is still reached in a few rounds. An RVE solve's DEM steps scale with
    # its increment: one wild iterate of 50x the step asked one RVE for 50x a straight
    # solve's DEM work (docs/convergence.md). 0: unbounded
    iterate_bound: float = 0.0
    # (the displacement criterion, the secant Newton matrix and predictor, the noise-aware
    # convergence, cheap rounds, two_pass and stall_cut were measured and deleted:
    # coupled.scene.RETIRED says why)

    def __post_init__(self):
        if self.predictor not in PREDICTORS:
            raise ValueError(f"predictor must be {'|'.join(PREDICTORS)}")
        if self.linear_solver not in ("auto", *LINEAR_KINDS):
            raise ValueError(f"linear_solver must be auto|{'|'.join(LINEAR_KINDS)}")
        if self.iterate_bound and self.iterate_bound < 1.0:
            raise ValueError(f"iterate_bound must be 0 (off) or >= 1, got {self.iterate_bound!r}")
        if not 0.0 <= self.tangent_floor <= 1.0:
            raise ValueError(f"tangent_floor must be in [0, 1], got {self.tangent_floor!r}")


REFERENCE = SolverOptions(rtol_force=1e-2, substeps=4, iterate_bound=4.0)
"""The [solver] defaults a scene gets (coupled/scene/keys.py): the converged reference's
setting, chosen on 2026-12-24 by the refinement study (docs/convergence.md) — rtol_force
0.01 (was 0.03), every load step in 4 committed sub-steps (was 1), Newton's iterates bounded
at 4× the step's own size (was unbounded). Cheaper than the settings before it (0.68× the
DEM steps on the small default scene) and nearer the limit; runs stored before read as they
ran (coupled.scene.CHANGED_DEFAULTS). The class defaults above stay the solver's own, which
the analytic verification builds on."""
