"""The lumen's wall on the rod's nodes, with Coulomb friction (docs/cosserat.md, "Wall and friction").

Normal force: the chain's wall law, called, not copied: a node of the rod's centerline at
penetration ``delta = d + r - R`` (:meth:`mcr_opt.lumen.Tube.penetration`) feels
``ell * f(delta)`` along ``-(n - grad R)`` (:func:`mcr_opt.replay.contact.wall_law`,
the same foundation modulus ``k_w`` of :mod:`mcr_opt.lumen` as the chain's contact
replay), with ``ell`` the node's share of the rod's length.

Friction: Coulomb's law regularised by an elastic stick (Cundall and Strack, "A discrete
numerical model for granular assemblies", Geotechnique 29(1), 1979, the tangential law of
the discrete-element method). Each touching node carries a tangential spring anchored
where it touched: its stretch ``u`` grows with the node's tangential velocity,
``u += v_t dt`` (kept in the wall's tangent plane), the friction force is
``F_t = -k_t ell u`` as long as ``|F_t| <= mu |F_n|`` (stick), and otherwise
``F_t = -mu |F_n| u / |u|`` with the anchor dragged so that ``|k_t ell u| = mu |F_n|``
(slip). A node that leaves the wall forgets its anchor. Unlike a velocity-regularised
law (a friction that vanishes with the speed), this one holds a stuck rod at rest, so a
quasi-static relaxation to rest is honest: the rod sticks where ``|F_t| < mu |F_n|``,
within the elastic stretch ``|u| <= mu F_n / (k_t ell) = mu delta`` for ``k_t = k_w``.
"""

from __future__ import annotations

import numpy as np

from ..lumen import Tube
from .contact import wall_law


def _numba_within():
    from numba import njit

    @njit(cache=True)
    def within(position, reference, slack, first):
        for i in range(first, position.shape[1]):
            d2 = 0.0
            for a in range(3):
                d = position[a, i] - reference[a, i]
                d2 += d * d
            if d2 >= slack[i] * slack[i]:
                return False
        return True

    return within


_WITHIN = None


def _within(position, reference, slack, first) -> bool:
    """Every node from ``first`` on moved less than its ``slack`` (numba: the check runs
    every time step)."""
    global _WITHIN
    if _WITHIN is None:
        _WITHIN = _numba_within()
    return bool(_WITHIN(position, reference, slack, first))


class WallFriction:
    """Wall and friction forces on the rod's nodes (world frame), with the stick state."""

    def __init__(self, tube: Tube, robot_radius_m: float, k_w: float, mu: float, n_nodes: int,
                 tangential_stiffness: float | None = None):
        self.tube, self.r, self.k_w, self.mu = tube, float(robot_radius_m), float(k_w), float(mu)
        self.k_t = float(k_w if tangential_stiffness is None else tangential_stiffness)  # per unit length [N/m^2]
        self.u = np.zeros((3, n_nodes))  # the stick springs' stretch
        self.f_t = np.zeros(n_nodes)  # |F_t| per node at the last evaluation [N]
        self.f_n = np.zeros(n_nodes)  # |F_n| per node [N]
        # the last positions found clear of the wall, and by how much (see _still_clear)
        self._clear_pos, self._clear_free, self._slack = None, None, None
        self._lipschitz = 1.0 + float(np.max(np.abs(tube.slope)))  # of the penetration in p

    def forces(self, position, velocity, node_length, first: int, dt) -> np.ndarray | None:
        """(3, n) forces on the nodes at these positions and velocities, or None where
        nothing touches; nodes ``first`` on are out of the sleeve (the others are held
        and touch nothing)."""
        if self._still_clear(position, first):
            return None
        F = np.zeros_like(position)
        free = np.zeros(position.shape[1], dtype=bool)
        free[first:] = True
        idx = np.flatnonzero(free)
        pen = self.tube.penetration(position[:, idx].T, self.r) if idx.size else np.zeros(0)
        touching = idx[pen > 0.0]
        if touching.size == 0:
            self._clear_pos, self._clear_free, self._slack = position.copy(), first, np.full(position.shape[1], np.inf)
            self._slack[idx] = -pen / self._lipschitz
        released = np.setdiff1d(np.arange(position.shape[1]), touching)
        self.u[:, released] = 0.0
        self.f_t[released] = 0.0
        self.f_n[released] = 0.0
        if touching.size == 0:
            return None
        delta = pen[pen > 0.0]
        pr = self.tube.project(position[:, touching].T)
        grad = pr.normal - pr.radius_gradient  # d delta / d p (the chain's contact replay's n_j)
        ell = node_length[touching]
        f = ell * wall_law(delta, self.k_w)[1]  # |F_n| / |grad|
        Fn = -(f[:, None] * grad)
        F[:, touching] = Fn.T
        fn = np.linalg.norm(Fn, axis=1)
        self.f_n[touching] = fn
        if self.mu == 0.0:
            return F
        nhat = grad / np.linalg.norm(grad, axis=1)[:, None]
        v = velocity[:, touching].T
        u = self.u[:, touching].T + dt * v
        u -= np.einsum("ij,ij->i", u, nhat)[:, None] * nhat  # in the tangent plane
        k = (self.k_t * ell)[:, None]
        Ft = -k * u
        mag = np.linalg.norm(Ft, axis=1)
        cap = self.mu * fn
        slip = mag > cap
        Ft[slip] *= (cap[slip] / mag[slip])[:, None]
        u[slip] = -Ft[slip] / k[slip]
        self.u[:, touching] = u.T
        self.f_t[touching] = np.linalg.norm(Ft, axis=1)
        F[:, touching] += Ft.T
        return F

    def _still_clear(self, position, first: int) -> bool:
        """Whether every free node is certainly still clear without projecting it: the
        penetration changes by at most ``1 + max |dR/ds|`` times a node's move, so a move
        below the slack it had at the last look cannot reach the wall (the same free
        nodes only). The projection is the step's main cost otherwise."""
        if self._clear_pos is None or first != self._clear_free:
            return False
        return _within(position, self._clear_pos, self._slack, first)

    def tangential_magnitude(self) -> np.ndarray:
        """|F_t| per node at the last evaluation [N]."""
        return self.f_t.copy()
