"""The lumen wall in the replay: a potential on the segment points (docs/replay.md).

Each free segment end j (the origin is held by the sleeve) sits at distance d_j from the
path, where the lumen radius is R_j (:class:`mcr_opt.lumen.Tube`); the robot's surface
crosses the wall by ``delta_j = d_j + r - R_j`` when that is positive. The wall is a
frictionless elastic foundation, force per unit length ``k_w delta`` along the wall's
normal (the law's ``k_w``: :mod:`mcr_opt.lumen`; within the first ``EDGE_M`` of
penetration the stiffness rises from zero, :func:`wall_law`), lumped on the points by the
trapezoid rule over the segments (length ``ell_j``), so its energy is

    W(q) = sum_j ell_j phi(delta_j),  phi(delta) ~ 1/2 k_w delta^2,

added to the chain's U. Its derivatives are exact: with J_j = d p_j / d q
(column e: ``w_e x (p_j - o_e)`` for the joints proximal to j),
``grad W = sum_j ell_j phi'_j J_j^T n_j`` (n_j = d delta_j / d p_j) and
``hess W = sum_j ell_j J_j^T (phi''_j n_j n_j^T + phi'_j d^2 delta_j / dp^2) J_j`` plus the
curvature of the chain, ``sum_j c_j . d^2 p_j / dq_e dq_f`` with ``c_j = ell_j phi'_j n_j``,
which for f <= e is ``w_f . (Q_e w_e - (C_e . w_e) o_e - s_e w_e)`` (Q_e, C_e, s_e: the
sums over the points distal to joint e of ``p_j c_j^T``, ``c_j``, ``c_j . (p_j - o_e)``).

Where no point touches, W and its derivatives are zero and the chain's own evaluator
(structured O(n) Hessian) is used unchanged; where one does, the Hessian is the dense
one plus the wall's (:class:`~mcr_opt.replay.lapack.DenseHessian`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import model
from ..lumen import Tube, wall_for
from .lapack import DenseHessian


EDGE_M = 1e-6  # the band of penetration over which the wall's stiffness rises from 0 to k_w


def wall_law(delta, k_w: float):
    """(energy, force, stiffness) per unit length at penetrations delta > 0: ``k_w delta``
    beyond the first ``EDGE_M``, and within it a force ``k_w delta^2 / (2 EDGE_M)`` whose
    stiffness rises linearly from zero, so that the energy is twice continuously
    differentiable (a kink in the Hessian makes Newton's method cycle between a step
    into the wall and one out of it)."""
    e = EDGE_M
    inner = delta < e
    energy = k_w * np.where(inner, delta**3 / (6 * e), 0.5 * delta**2 - 0.5 * e * delta + e**2 / 6)
    force = k_w * np.where(inner, delta**2 / (2 * e), delta - 0.5 * e)
    stiffness = k_w * np.where(inner, delta / e, 1.0)
    return energy, force, stiffness


def point_weights(lengths) -> np.ndarray:
    """ell_j of the free segment ends j = 1..n: half of each adjacent segment (trapezoid)."""
    lengths = np.asarray(lengths, dtype=float)
    ell = 0.5 * lengths.copy()
    ell[:-1] += 0.5 * lengths[1:]
    return ell


class ContactChain:
    """An evaluator (:func:`mcr_opt.replay.chain.new_evaluator`) with the wall added.

    ``tube`` is the lumen in the chain's base frame, ``lengths_of()`` the free segments'
    lengths of the chain being evaluated (the partial base segment included).
    """

    def __init__(self, base, tube: Tube, robot_radius_m: float, stiffness_N_per_m2: float, lengths_of):
        self.base, self.tube, self.r, self.k_w = base, tube, float(robot_radius_m), float(stiffness_N_per_m2)
        self.lengths_of = lengths_of
        self.name = base.name
        # a pose known to be clear of the wall, by `slack` [m] at each point, with the chain's lengths then
        self._clear_q, self._clear_lengths, self._slack = None, None, None
        self._lipschitz = 1.0 + float(np.max(np.abs(tube.slope)))  # of the penetration in p

    def wall(self, q, order: int = 2):
        """(W, dW/dq (3n,) if order >= 1, d2W/dq2 (3n, 3n) if order 2); the derivatives are
        None where nothing touches."""
        q = np.asarray(q, dtype=float).reshape(-1, 3)
        if q.size == 0:
            return 0.0, None, None
        lengths = self.lengths_of()
        if self._still_clear(q, lengths):
            return 0.0, None, None
        pts = self.base.points(q, lengths)
        pen = self.tube.penetration(pts[1:], self.r)
        if np.max(pen) <= 0.0:  # the common case: nothing touches
            self._clear_q, self._clear_lengths, self._slack = q.copy(), lengths, -pen
            self._reach = self._lipschitz * np.cumsum(lengths)
            return 0.0, None, None
        active = np.flatnonzero(pen > 0)
        ell = point_weights(lengths)[active]
        energy, force, stiffness = wall_law(pen[active], self.k_w)
        W = float(np.sum(ell * energy))
        if order == 0:
            return W, None, None
        j = active + 1  # point indices
        pj = pts[j]
        pr = self.tube.project(pj)  # the touching points' nearest points, normals, radius slopes
        n_vec = pr.normal - pr.radius_gradient  # d delta / d p
        axes, _ = model.elementary_frames(q)
        ne = q.size
        seg = np.repeat(np.arange(len(q)), 3)
        origins = pts[seg]  # o_e: the proximal end of joint e's segment
        distal = seg[None, :] < j[:, None]  # (na, ne): joint e moves point j
        # J_j[:, e] = w_e x (p_j - o_e) for seg(e) < j
        lever = model._cross(axes[None, :, :], pj[:, None, :] - origins[None, :, :]) * distal[:, :, None]
        c = (ell * force)[:, None] * n_vec  # (na, 3): minus the wall's force on each point
        grad = np.einsum("aej,aj->e", lever, c)
        if order == 1:
            return W, grad, None
        K = ell[:, None, None] * (stiffness[:, None, None] * n_vec[:, :, None] * n_vec[:, None, :]
                                  + force[:, None, None] * self.tube.distance_hessian(pj, pr))
        Lt = lever.transpose(0, 2, 1)  # (na, 3, ne)
        H = Lt.reshape(-1, ne).T @ (K @ Lt).reshape(-1, ne)  # sum_j J_j^T K_j J_j
        # the chain's curvature: sums over the points distal to each joint
        C_e = distal.T @ c  # (ne, 3)
        cp_e = distal.T @ np.einsum("aj,aj->a", c, pj)
        Qw_e = (distal * (c @ axes.T)).T @ pj  # Q_e w_e = sum_j p_j (c_j . w_e)
        s_e = cp_e - np.einsum("ej,ej->e", C_e, origins)
        a_e = Qw_e - np.einsum("ej,ej->e", C_e, axes)[:, None] * origins - s_e[:, None] * axes
        T = a_e @ axes.T  # T[e, f] = a_e . w_f, the curvature for f <= e
        H += np.where(model._lower_mask(ne), T, T.T)
        return W, grad, H

    def touching(self, q) -> frozenset:
        """The free segment ends (1-based) beyond the wall at q."""
        q = np.asarray(q, dtype=float).reshape(-1, 3)
        lengths = self.lengths_of()
        if q.size == 0 or self._still_clear(q, lengths):
            return frozenset()
        pen = self.tube.penetration(self.base.points(q, lengths)[1:], self.r)
        return frozenset((np.flatnonzero(pen > 0) + 1).tolist())

    def _still_clear(self, q, lengths) -> bool:
        """Whether q is certainly clear of the wall without looking: point j moves by at
        most ``s_j sum_(e proximal to j) |dq_e|`` from the last pose found clear (s_j its
        arc length from the base: the lever of every joint proximal to it), and its
        penetration changes by at most ``1 + max |dR/ds|`` times its move, so a move below
        the slack it had there cannot reach the wall. The same chain only (its lengths
        unchanged)."""
        last = self._clear_q
        if last is None or lengths is not self._clear_lengths or last.shape != q.shape:
            return False
        moved = np.cumsum(np.abs(q - last).sum(axis=1)) * self._reach
        return bool((moved < self._slack).all())

    # the evaluator interface (mcr_opt.replay.chain); gravity, where there is any, is the
    # base evaluator's (the wall adds its own terms on top)
    def derivatives(self, q, k, m, B, gravity=None):
        U, g, H = self.base.derivatives(q, k, m, B, gravity)
        W, gW, HW = self.wall(q, 2)
        if gW is None:
            return U, g, H
        return U + W, g + gW, DenseHessian(H.dense_lower() + HW)

    def gradient(self, q, k, m, B, gravity=None):
        U, g = self.base.gradient(q, k, m, B, gravity)
        W, gW, _ = self.wall(q, 1)
        return (U, g) if gW is None else (U + W, g + gW)

    def energy(self, q, k, m, B, gravity=None) -> float:
        return self.base.energy(q, k, m, B, gravity) + self.wall(q, 0)[0]

    def points(self, q, lengths) -> np.ndarray:
        return self.base.points(q, lengths)


def frame_contact(points_m, lengths, tube: Tube, robot_radius_m: float, k_w: float | None):
    """Per frame: (clearance per point (n+1,) [m], wall force per point (n+1,) [N], 0
    without a wall) from the frame's points (origin first) in the tube's frame."""
    clearance = -tube.penetration(points_m, robot_radius_m)
    force = np.zeros(len(points_m))
    if k_w is not None and len(points_m) > 1 and np.min(clearance[1:]) < 0.0:
        pr = tube.project(points_m[1:])
        n_vec = pr.normal - pr.radius_gradient
        per_length = wall_law(np.maximum(-clearance[1:], 0.0), k_w)[1]
        force[1:] = point_weights(lengths) * per_length * np.linalg.norm(n_vec, axis=1)
    return clearance, force


@dataclass(frozen=True)
class LumenContact:
    """What a replay needs of the lumen: the tube (world frame), the robot's radius and the
    wall's foundation modulus k_w [N/m^2] (None: clearance measured, no wall force)."""

    tube: Tube
    robot_radius_m: float
    wall_N_per_m2: float | None


def lumen_contact(lumen, path_points_world, robot_diameter_m: float, bending_EI: float,
                  wall: bool = True) -> LumenContact:
    """The :class:`LumenContact` of a :class:`mcr_opt.lumen.Lumen` around this path;
    ``bending_EI`` [N m^2] the robot's (:attr:`~mcr_opt.replay.chain.ChainDesign.bending_EI_Nm2`)."""
    k_w = wall_for(lumen, robot_diameter_m, bending_EI).stiffness_N_per_m2 if wall else None
    return LumenContact(lumen.tube(path_points_world), 0.5 * robot_diameter_m, k_w)
