"""Micro-to-macro formulas of Guo & Zhao (2016), on plain numpy arrays of contacts.

Nothing here knows YADE: the RVE engine extracts a :class:`ContactSet` and these functions
turn it into the homogenized quantities the FEM and the reports read.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from data_schema.invariants import deviator, symmetric


@dataclass(frozen=True)
class ContactSet:
    """The real contacts of one periodic packing (m contacts).

    ``branch`` d^c joins the centre of particle 2's periodic image to particle 1's centre;
    ``normal_force`` and ``shear_force`` are the contact force components f^c as the contact
    law stores them, so that ``love_stress`` has the solid-mechanics sign (tension positive).
    """

    branch: np.ndarray        # (m, 3) m
    normal: np.ndarray        # (m, 3) unit contact normal n^c
    normal_force: np.ndarray  # (m, 3) N
    shear_force: np.ndarray   # (m, 3) N
    kn: np.ndarray            # (m,) N/m
    ks: np.ndarray            # (m,) N/m
    ids: np.ndarray           # (m, 2) particle ids

    def __len__(self) -> int:
        return self.branch.shape[0]

    @property
    def force(self) -> np.ndarray:
        return self.normal_force + self.shear_force


def love_stress(contacts: ContactSet, volume: float) -> np.ndarray:
    """Love's formula, eq. (6): σ_ij = (1/V) Σ_c f_i^c d_j^c (not symmetrized)."""
    return np.einsum("ci,cj->ij", contacts.force, contacts.branch) / volume


def homogenized_tangent(contacts: ContactSet, volume: float) -> np.ndarray:
    """Tangent operator, eq. (9), with the minor symmetries of the strain it acts on.

    D_ijkl = (1/V) Σ_c [k_n S^n_ij S^n_kl + k_t S^t_ij S^t_kl], S^n = sym(n^c ⊗ d^c),
    S^t = sym(t^c ⊗ d^c), t^c the direction of the shear force (no term where it is zero),
    the form of YADE's ``Shop::getStressAndTangent`` used by the authors' code.
    """
    fs = contacts.shear_force
    fs_norm = np.linalg.norm(fs, axis=1)
    t = np.divide(fs, fs_norm[:, None], out=np.zeros_like(fs), where=fs_norm[:, None] > 0)
    sn = symmetric(np.einsum("ci,cj->cij", contacts.normal, contacts.branch))
    st = symmetric(np.einsum("ci,cj->cij", t, contacts.branch))
    d = (np.einsum("c,cij,ckl->ijkl", contacts.kn, sn, sn)
         + np.einsum("c,cij,ckl->ijkl", contacts.ks, st, st))
    return d / volume


def fabric_tensor(normals: np.ndarray) -> np.ndarray:
    """Contact-normal fabric, eq. (14): φ = (1/N_c) Σ n^c ⊗ n^c (tr φ = 1)."""
    if len(normals) == 0:
        return np.full((3, 3), np.nan)
    return np.einsum("ci,cj->ij", normals, normals) / len(normals)


def deviatoric_fabric(fabric: np.ndarray) -> np.ndarray:
    """F_a = 15/2 dev φ, the coefficient tensor of eq. (15)."""
    return 7.5 * deviator(fabric)


def fabric_anisotropy(fabric: np.ndarray) -> np.ndarray:
    """Scalar anisotropy F_a = sqrt(3/2 F_a : F_a) of the tensor in eq. (15)."""
    fa = deviatoric_fabric(fabric)
    return np.sqrt(1.5 * np.einsum("...ij,...ij->...", fa, fa))


def void_ratio(cell_volume: float, radii: np.ndarray) -> float:
    """e = (V − V_s) / V_s with V_s the volume of the spheres (overlaps neglected)."""
    vs = 4.0 / 3.0 * np.pi * np.sum(np.asarray(radii) ** 3)
    return (cell_volume - vs) / vs


def mean_rotation(rotations: np.ndarray) -> np.ndarray:
    """Accumulated average particle rotation, eq. (16): θ = (1/N_p) Σ θ^p (rad)."""
    return np.mean(rotations, axis=0)


def coordination_number(n_contacts: int, n_particles: int) -> float:
    """Mean coordination number Z = 2 N_c / N_p."""
    return 2.0 * n_contacts / n_particles
