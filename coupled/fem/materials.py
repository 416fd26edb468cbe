"""Analytic Gauss-point materials implementing ``coupled.constitutive.Material``.

They exist to verify the FEM (patch tests, closed forms, Newton convergence); the DEM RVE
pool is the production material.  Both share one incremental, objective update over the
step's displacement-gradient increment H = ∇Δu (measured on the start-of-step geometry):

    F = I + H = R U  (polar decomposition),   ε = U − I,
    σ = R (σ_n + Δσ(ε)) Rᵀ,

so a pure rotation increment rotates the committed stress and produces no strain.  The
tangent dσ/dH returned with every trial is the exact derivative of this map (rotation terms
included), so Newton converges quadratically when the FEM Jacobian is exact.
``objective=False`` replaces the update by the small-strain σ = σ_n + Δσ(sym H).

Sign convention: tension positive (eq. 1); p = −tr σ / 3 (eq. 7).
"""
from __future__ import annotations

import numpy as np

from coupled.constitutive import Material, Response

I3 = np.eye(3)
_EPS = np.array([[[0, 0, 0], [0, 0, 1], [0, -1, 0]], [[0, 0, -1], [0, 0, 0], [1, 0, 0]],
                 [[0, 1, 0], [-1, 0, 0], [0, 0, 0]]], float)  # Levi-Civita ε_ijk


def isotropic_tensor(lam: float, mu: float) -> np.ndarray:
    """C_ijkl = λ δ_ij δ_kl + μ (δ_ik δ_jl + δ_il δ_jk)  (3,3,3,3)."""
    return (lam * np.einsum("ij,kl->ijkl", I3, I3)
            + mu * (np.einsum("ik,jl->ijkl", I3, I3) + np.einsum("il,jk->ijkl", I3, I3)))


def _polar(F: np.ndarray):
    """Rotation R and right stretch U of F (n,3,3) via SVD (det F > 0 assumed)."""
    W, s, Vt = np.linalg.svd(F)
    R = W @ Vt
    U = np.einsum("nki,nk,nkj->nij", Vt, s, Vt)
    return R, U


def _skew_from_axial(w: np.ndarray) -> np.ndarray:
    """[w]× for w (..., 3): Ω v = w × v."""
    return -np.einsum("ijk,...k->...ij", _EPS, w)


def _axial(A: np.ndarray) -> np.ndarray:
    """Axial vector of the skew part: A − Aᵀ = 2 [a]× → a (..., 3)."""
    return -0.5 * np.einsum("ijk,...ij->...k", _EPS, A)


class IncrementalMaterial(Material):
    """Shared objective incremental update; subclasses give Δσ(ε) and dΔσ/dε.

    Subclasses implement ``_increment(eps) -> (dsig (n,3,3), C (n,3,3,3,3))`` where eps is
    the symmetric strain increment and C = ∂Δσ/∂ε (may use the committed state).
    """

    def __init__(self, n_points: int, initial_stress=None, objective: bool = True):
        self._n = int(n_points)
        s0 = np.zeros((3, 3)) if initial_stress is None else np.asarray(initial_stress, float)
        self._stress = np.broadcast_to(s0, (self._n, 3, 3)).copy()
        self.objective = objective
        self._tangent = self._evaluate(np.zeros((self._n, 3, 3)))[1]
        self._pending = None

    # ---- protocol (n_points, stress, tangent from Material) ------------------------
    def trial(self, grad_du: np.ndarray) -> Response:
        H = np.asarray(grad_du, float)
        if H.shape != (self._n, 3, 3):
            raise ValueError(f"grad_du must be ({self._n},3,3), got {H.shape}")
        sig, D = self._evaluate(H)
        self._pending = (sig, D)
        return Response(stress=sig, tangent=D)

    def commit(self) -> None:
        if self._pending is None:
            raise RuntimeError("commit() without a trial")
        self._stress, self._tangent = self._pending
        self._pending = None
        self._on_commit()

    # ---- shared update -------------------------------------------------------------------
    def _on_commit(self) -> None:
        pass

    def _evaluate(self, H: np.ndarray):
        if not self.objective:
            eps = 0.5 * (H + H.transpose(0, 2, 1))
            dsig, C = self._increment(eps)
            D = 0.5 * (C + C.transpose(0, 1, 2, 4, 3))
            return self._stress + dsig, D
        F = I3 + H
        R, U = _polar(F)
        dsig, C = self._increment(U - I3)
        S = self._stress + dsig
        sig = R @ S @ R.transpose(0, 2, 1)
        # derivative along each unit direction dF = e_k ⊗ e_l (exact, see module docstring)
        E = np.zeros((9, 3, 3))
        E[np.arange(9), np.arange(9) // 3, np.arange(9) % 3] = 1.0
        M = np.einsum("nji,djk->ndik", R, E)                      # Rᵀ dF   (n,9,3,3)
        a = 2.0 * _axial(M)                                       # axial(M − Mᵀ)
        G = np.trace(U, axis1=1, axis2=2)[:, None, None] * I3 - U  # tr U I − U
        w = np.linalg.solve(G[:, None], a[..., None])[..., 0]     # ω  (n,9,3)
        Om = _skew_from_axial(w)                                  # Rᵀ dR
        dU = M - Om @ U[:, None]
        dU = 0.5 * (dU + dU.transpose(0, 1, 3, 2))
        dS = np.einsum("nijkl,ndkl->ndij", C, dU)
        RS = R @ S
        dR = R[:, None] @ Om
        dsig_d = (dR @ (S @ R.transpose(0, 2, 1))[:, None]
                  + (R[:, None] @ dS) @ R.transpose(0, 2, 1)[:, None]
                  + RS[:, None] @ dR.transpose(0, 1, 3, 2))
        D = dsig_d.reshape(self._n, 3, 3, 3, 3).transpose(0, 3, 4, 1, 2)  # (n,i,j,k,l)
        return sig, np.ascontiguousarray(D)

    def _increment(self, eps):  # pragma: no cover - abstract
        raise NotImplementedError


class LinearElastic(IncrementalMaterial):
    """Isotropic linear elasticity on the objective increment: Δσ = C : ε (E, ν)."""

    def __init__(self, E: float, nu: float, n_points: int, initial_stress=None,
                 objective: bool = True):
        self.E, self.nu = float(E), float(nu)
        self.lam = E * nu / ((1 + nu) * (1 - 2 * nu))
        self.mu = E / (2 * (1 + nu))
        self._C = isotropic_tensor(self.lam, self.mu)
        super().__init__(n_points, initial_stress, objective)

    def _increment(self, eps):
        n = eps.shape[0]
        return (np.einsum("ijkl,nkl->nij", self._C, eps),
                np.broadcast_to(self._C, (n, 3, 3, 3, 3)))


class PressureDependentElastic(IncrementalMaterial):
    """A nonlinear (hypo)elastic verification law with a pressure-dependent modulus.

    Over one increment with volumetric strain e_v = tr ε and deviatoric strain e = dev ε:

        p   = (p_n + p_a) exp(−e_v / κ) − p_a          (log-linear compression, K ∝ p)
        s   = s_n + 2 G_n e / (1 + ||e|| / γ_r),       G_n = g (p_n + p_a) / κ

    with p_n, s_n from the committed stress.  Smooth in ε with an exact tangent; strongly
    nonlinear within a step when increments approach κ or γ_r.  Not a soil model.
    """

    def __init__(self, n_points: int, kappa: float = 0.01, p_a: float = 10e3, g: float = 0.6,
                 gamma_r: float = 2e-3, initial_stress=None, objective: bool = True):
        self.kappa, self.p_a, self.g, self.gamma_r = float(kappa), float(p_a), float(g), float(gamma_r)
        super().__init__(n_points, initial_stress, objective)

    def _increment(self, eps):
        s_n = self._stress
        p_n = -np.trace(s_n, axis1=1, axis2=2) / 3.0
        pn_a = np.maximum(p_n + self.p_a, 1e-12 * self.p_a)
        ev = np.trace(eps, axis1=1, axis2=2)
        e = eps - ev[:, None, None] / 3.0 * I3
        ex = np.exp(-ev / self.kappa)
        dp = pn_a * (ex - 1.0)
        G = self.g * pn_a / self.kappa
        ne = np.sqrt(np.einsum("nij,nij->n", e, e))
        f = 1.0 / (1.0 + ne / self.gamma_r)
        dsig = -dp[:, None, None] * I3 + 2.0 * (G * f)[:, None, None] * e
        # tangent: d(−dp I)/dε = (p_n+p_a) ex / κ  I⊗I ;  d(2 G f e)/dε
        Iv = np.einsum("ij,kl->ijkl", I3, I3)
        Isym = 0.5 * (np.einsum("ik,jl->ijkl", I3, I3) + np.einsum("il,jk->ijkl", I3, I3))
        Pdev = Isym - Iv / 3.0
        C = (pn_a * ex / self.kappa)[:, None, None, None, None] * Iv
        C = C + (2.0 * G * f)[:, None, None, None, None] * Pdev
        with np.errstate(invalid="ignore", divide="ignore"):
            df = np.where(ne > 0, -f ** 2 / (self.gamma_r * np.where(ne > 0, ne, 1.0)), 0.0)
        C = C + (2.0 * G * df)[:, None, None, None, None] * np.einsum("nij,nkl->nijkl", e, e)
        return dsig, C
