"""Minimum strain energy joint angles for given link directions (paper Sec. III-A).

A centerline fixes every link's axis d_i = R_i[:, 2] but not its twist about it. Write
each link frame as ``R_i = F_i Rz(phi_i)``, with F_i the parallel-transport frames
(F_-1 = I, the base; F_i turns F_(i-1) by the smallest rotation taking d_(i-1) to d_i)
and phi_i the free twist. Joint i's relative rotation
``R_(i-1)^T R_i = Rz(-phi_(i-1)) F_(i-1)^T F_i Rz(phi_i)`` depends on two neighbouring
twists only, and (qx, qy, qz) is its x-y-z Euler decomposition (docs/conventions.md). The
strain energy 1/2 sum k q^2 is therefore a sum of pair terms along the chain, and its
global minimum over the twists is found by dynamic programming on a grid of phi, then
polished by BFGS; the parallel-transport start (phi = 0) is polished too and the lower
of the two kept.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from ..model import smallest_rotation

GRID = 72  # twist grid of the global search: 5 degrees, well inside one energy basin
_FD = 1e-6  # central-difference step of the polish gradient [rad]


def euler_xyz(R: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles (qx, qy, qz) with Rx(qx) Ry(qy) Rz(qz) = R, and their energy 1/2 k q^2.

    Every rotation has two x-y-z decompositions, (a, b, c) and (a+pi, pi-b, c+pi); the
    one of lower energy is returned (the second only wins for joint bends past 90 deg).
    ``R`` has shape (..., 3, 3).
    """
    # R = Rx(a) Ry(b) Rz(c): third column (sin b, -sin a cos b, cos a cos b),
    # first row (cos b cos c, -cos b sin c, sin b)
    b = np.arcsin(np.clip(R[..., 0, 2], -1.0, 1.0))
    a = np.arctan2(-R[..., 1, 2], R[..., 2, 2])
    c = np.arctan2(-R[..., 0, 1], R[..., 0, 0])
    q1 = np.stack([a, b, c], axis=-1)
    q2 = _wrap(np.stack([a + np.pi, np.pi - b, c + np.pi], axis=-1))
    e1 = 0.5 * (q1**2 @ k)
    e2 = 0.5 * (q2**2 @ k)
    use2 = e2 < e1
    return np.where(use2[..., None], q2, q1), np.where(use2, e2, e1)


def _wrap(x):
    return (x + np.pi) % (2 * np.pi) - np.pi


def _rz(phi):
    phi = np.asarray(phi, dtype=float)
    c, s = np.cos(phi), np.sin(phi)
    out = np.zeros(phi.shape + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = 1.0
    return out


def transport_frames(directions: np.ndarray) -> np.ndarray:
    """Parallel-transport link frames F_i (z along d_i), starting from the base frame."""
    d = np.asarray(directions, dtype=float)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    frames = np.empty((len(d), 3, 3))
    prev_d, prev_f = np.array([0.0, 0, 1]), np.eye(3)  # the unbent robot along base +z
    for i, di in enumerate(d):
        prev_f = smallest_rotation(prev_d, di) @ prev_f
        prev_f[:, 2] = di  # keep z exact against rounding
        prev_d = di
        frames[i] = prev_f
    return frames


class _Chain:
    """Pair energies e_i(phi_(i-1), phi_i) for fixed transport frames."""

    def __init__(self, frames: np.ndarray, k: np.ndarray):
        prev = np.concatenate([np.eye(3)[None], frames[:-1]])
        self.M = np.einsum("nji,njk->nik", prev, frames)  # F_(i-1)^T F_i
        self.k = k

    def joints(self, phi: np.ndarray):
        """Joint angles (n, 3) and per-joint energies for twists phi (n,)."""
        prev = np.concatenate([[0.0], phi[:-1]])
        R = _rz(-prev) @ self.M @ _rz(phi)
        return euler_xyz(R, self.k)

    def energy(self, phi) -> float:
        return float(np.sum(self.joints(phi)[1]))

    def gradient(self, phi) -> np.ndarray:
        # e_i depends on phi_(i-1) (as "prev") and phi_i (as "cur"): 4 vectorised passes
        n = len(phi)
        prev = np.concatenate([[0.0], phi[:-1]])
        grad = np.zeros(n)

        def e(p, c):
            return euler_xyz(_rz(-p) @ self.M @ _rz(c), self.k)[1]

        grad += (e(prev, phi + _FD) - e(prev, phi - _FD)) / (2 * _FD)
        d_prev = (e(prev + _FD, phi) - e(prev - _FD, phi)) / (2 * _FD)
        grad[:-1] += d_prev[1:]  # joint 0's "prev" is the base: not a variable
        return grad

    def grid_search(self, grid: np.ndarray) -> np.ndarray:
        """Global minimum over phi in grid^n by dynamic programming along the chain."""
        n, G = len(self.M), len(grid)
        rz = _rz(grid)
        value = euler_xyz(self.M[0] @ rz, self.k)[1]  # joint 0: base twist is 0
        back = np.zeros((n, G), dtype=int)
        for i in range(1, n):
            R = np.einsum("aij,jk,bkl->abil", np.swapaxes(rz, 1, 2), self.M[i], rz)
            cost = value[:, None] + euler_xyz(R, self.k)[1]  # [prev a, cur b]
            back[i] = np.argmin(cost, axis=0)
            value = cost[back[i], np.arange(G)]
        idx = np.empty(n, dtype=int)
        idx[-1] = int(np.argmin(value))
        for i in range(n - 1, 0, -1):
            idx[i - 1] = back[i, idx[i]]
        return grid[idx]


def min_energy_joint_angles(directions: np.ndarray, stiffness, grid: int = GRID):
    """Joint angles (n, 3) [rad] of minimum strain energy with link axes ``directions``.

    ``directions`` (n, 3): each link's axis in the base frame (need not be unit);
    ``stiffness``: (3,) joint stiffness (kx, ky, kz), the same for every joint (only
    ratios matter). Returns ``(q, info)``, info holding the energy of each start.
    """
    d = np.asarray(directions, dtype=float)
    k = np.asarray(stiffness, dtype=float).reshape(3)
    k = k / k.max()  # the argmin depends on ratios only; keeps the optimiser well scaled
    frames = transport_frames(d)
    chain = _Chain(frames, k)
    # index G//2 is exactly 0, so a planar path's symmetric minimum phi = 0 is on the grid
    phis = 2 * np.pi * (np.arange(grid) - grid // 2) / grid
    starts = {"grid": chain.grid_search(phis), "transport": np.zeros(len(d))}
    results = {}
    for name, phi0 in starts.items():
        res = minimize(chain.energy, phi0, jac=chain.gradient, method="BFGS",
                       options={"gtol": 1e-9, "maxiter": 200 * len(d)})
        results[name] = (float(res.fun), res.x)
    # keep the grid start unless the transport start is lower by more than rounding
    best = min(results, key=lambda nm: (round(results[nm][0], 12), nm != "grid"))
    phi = results[best][1]
    q, _ = chain.joints(phi)
    q[np.abs(q) < 1e-13] = 0.0  # exact zeros for planar paths rather than 1e-17 noise
    info = {"start_energies": {nm: e * float(np.max(stiffness)) for nm, (e, _) in results.items()},
            "chosen_start": best}
    return q, info
