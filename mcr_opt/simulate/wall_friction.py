"""The lumen's wall on the rod's nodes, with Coulomb friction (docs/cosserat.md, "Wall and friction").

Normal force: the chain's wall law, called, not copied: a node of the rod's centerline at
penetration ``delta = d + r - R`` (:meth:`mcr_opt.lumen.Tube.penetration`) feels
``ell * f(delta)`` along ``-(n - grad R)`` (:func:`mcr_opt.simulate.contact.wall_law`,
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


class WallFriction:
    """Wall and friction forces on the rod's nodes (world frame), with the stick state."""

    def __init__(self, tube: Tube, robot_radius_m: float, k_w: float, mu: float, n_nodes: int,
                 tangential_stiffness: float | None = None):
        self.tube, self.r, self.k_w, self.mu = tube, float(robot_radius_m), float(k_w), float(mu)
        self.k_t = float(k_w if tangential_stiffness is None else tangential_stiffness)  # per unit length [N/m^2]
        self.u = np.zeros((3, n_nodes))  # the stick springs' stretch
        self.f_t = np.zeros(n_nodes)  # |F_t| per node at the last evaluation [N]
        self.f_n = np.zeros(n_nodes)  # |F_n| per node [N]

    def forces(self, position, velocity, node_length, free, dt) -> np.ndarray:
        """(3, n) forces on the nodes at these positions and velocities; ``free``: the
        nodes out of the sleeve (the others are held and touch nothing)."""
        F = np.zeros_like(position)
        idx = np.flatnonzero(free)
        pen = self.tube.penetration(position[:, idx].T, self.r) if idx.size else np.zeros(0)
        touching = idx[pen > 0.0]
        released = np.setdiff1d(np.arange(position.shape[1]), touching)
        self.u[:, released] = 0.0
        self.f_t[released] = 0.0
        self.f_n[released] = 0.0
        if touching.size == 0:
            return F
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

    def tangential_magnitude(self) -> np.ndarray:
        """|F_t| per node at the last evaluation [N]."""
        return self.f_t.copy()
