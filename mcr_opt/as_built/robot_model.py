"""The robot as built as a function of a few parameters, with exact sensitivities of what
a tracker measures (docs/as_built.md, "The model").

Parameters theta, in this order (every one zero for the robot as designed):

- per link i, ``delta_i`` (2): its moment direction ``normalize(u_i + d1 e1_i + d2 e2_i)``,
  with ``e1_i, e2_i`` a fixed orthonormal basis normal to the designed direction u_i
  (about a radian each at most; a few degrees in practice);
- per link i, ``rho_i``: its moment ``exp(rho_i)`` x the designed one;
- the stray field ``b`` (3, mT, world frame): the coils make ``B_sent + b``.

The joint stiffness stays the design's: moment and stiffness enter the equilibrium only as
their ratio (docs/conventions.md), so ``exp(rho_i)`` is the ratio of link i's moment to
its stiffness relative to the design's, and a stiffness scale or a coil gain common to all
links cannot be told from the moments' common scale (the gauge, stated in every result).

A prediction replays the run's commands as the rig executed them (the replay's own
continuation: field first, then the advance) and takes, at each measured frame, the
robot's points at the frame's 1 mm arcs. Their derivative in theta is the implicit
function theorem at that equilibrium, dq/dtheta = -H^-1 dg/dtheta (g the energy
gradient, H its Hessian; :func:`mcr_opt.model.equilibrium_sensitivities`), exact: the
replay's branch is what is differentiated, not a finite difference across it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .. import model
from ..replay.chain import ChainDesign, Replayer
from ..replay.segments import FreeChain, arc_weights
from ..rig_conditions import RigCondition

MM = 1e-3
MT = 1e-3


def tangent_basis(u) -> np.ndarray:
    """(N, 2, 3): two unit vectors normal to each unit direction u_i and to each other."""
    u = np.asarray(u, dtype=float)
    helper = np.where(np.abs(u[:, [0]]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(u, e1)
    return np.stack([e1, e2], axis=1)


@dataclass(frozen=True)
class Prediction:
    """The points a tracker would measure at each observation and their sensitivities."""

    points_mm: list  # per observation: (n, 3)
    jacobians: list  # per observation: (n, 3, n_params) [mm per parameter unit]
    stable: bool  # every observed equilibrium stable


class AsBuiltModel:
    """Moments and stray field of a parameter vector, and the predicted frames of a run."""

    def __init__(self, design: ChainDesign, segments_per_link: int = 10):
        self.design = design
        self.S = int(segments_per_link)
        m = np.asarray(design.moments_body_Am2, dtype=float)
        self.n_links = len(m)
        self.size = np.linalg.norm(m, axis=1)
        if np.any(self.size <= 0):
            raise ValueError("every link needs a designed moment to identify its direction")
        self.u = m / self.size[:, None]
        self.basis = tangent_basis(self.u)
        self.R0 = np.asarray(design.base_rotation, dtype=float)

    @property
    def n_params(self) -> int:
        return 3 * self.n_links + 3

    def names(self) -> list[str]:
        return ([f"link {i} direction {a}" for i in range(self.n_links) for a in ("e1", "e2")]
                + [f"link {i} log moment" for i in range(self.n_links)] + [f"stray field {a}" for a in "xyz"])

    def split(self, theta):
        theta = np.asarray(theta, dtype=float)
        N = self.n_links
        return theta[:2 * N].reshape(N, 2), theta[2 * N:3 * N], theta[3 * N:3 * N + 3]

    def moments(self, theta) -> tuple[np.ndarray, np.ndarray]:
        """(moments (N, 3) body frame, d moments / d theta (N, 3, n_params))."""
        delta, rho, _ = self.split(theta)
        N = self.n_links
        v = self.u + np.einsum("ik,ikj->ij", delta, self.basis)
        norm = np.linalg.norm(v, axis=1)
        d = v / norm[:, None]
        scale = self.size * np.exp(rho)
        m = d * scale[:, None]
        J = np.zeros((N, 3, self.n_params))
        proj = (np.eye(3)[None] - d[:, :, None] * d[:, None, :]) / norm[:, None, None]
        for i in range(N):
            J[i, :, 2 * i:2 * i + 2] = scale[i] * proj[i] @ self.basis[i].T
            J[i, :, 2 * N + i] = m[i]
        return m, J

    def stray_T(self, theta) -> np.ndarray:
        return self.split(theta)[2] * MT

    def theta_of(self, moments_Am2, stray_mT=(0.0, 0.0, 0.0)) -> np.ndarray:
        """The parameters of given moments (body frame) and stray field: the inverse of
        :meth:`moments` (for a known robot, e.g. to score an identification)."""
        m = np.asarray(moments_Am2, dtype=float)
        size = np.linalg.norm(m, axis=1)
        t = m / size[:, None]
        along = np.sum(t * self.u, axis=1)
        delta = np.einsum("ij,ikj->ik", t, self.basis) / along[:, None]
        return np.concatenate([delta.ravel(), np.log(size / self.size), np.asarray(stray_mT, dtype=float)])

    def built_design(self, theta) -> ChainDesign:
        return replace(self.design, moments_body_Am2=self.moments(theta)[0])

    def predict(self, theta, run, jacobian: bool = True) -> Prediction:
        """Replay ``run``'s commands on the robot of ``theta`` and predict every observation."""
        m_link, dm_link = self.moments(theta)
        stray = self.stray_T(theta)
        design = replace(self.design, moments_body_Am2=m_link)
        replayer = Replayer(design, self.S, condition=RigCondition(field_offset_T=tuple(stray)))
        chain = FreeChain(design, self.S)
        link_of = np.arange(chain.n_total) // self.S
        by_row: dict[int, list] = {}
        for index, obs in enumerate(run.observations):
            by_row.setdefault(obs.rows_before, []).append(index)
        points: list = [None] * len(run.observations)
        jacobians: list = [None] * len(run.observations)
        stable = True
        for r, (insertion, field) in enumerate(run.commands, start=1):
            frame = replayer.row(insertion, field)
            stable &= bool(frame.stable)
            for index in by_row.get(r, ()):
                obs = run.observations[index]
                points[index], jacobians[index] = self._observe(
                    frame, obs, chain, link_of, dm_link, np.asarray(field, dtype=float) + stray, jacobian)
        return Prediction(points, jacobians, stable)

    def _observe(self, frame, obs, chain, link_of, dm_link, B_world, jacobian):
        """The frame's points at the observation's arcs (mm, base frame), and their Jacobian."""
        q = np.asarray(frame.joint_angles_rad, dtype=float).reshape(-1, 3)
        n, f = chain.layout(frame.insertion_m)
        k, m, lengths = chain.arrays(n, f)
        n_meas = len(obs.points_mm)
        W = arc_weights(lengths, MM)[:n_meas]
        pts = W @ model.chain_points(q, lengths) / MM
        if len(pts) < n_meas:  # the robot is shorter than the frame: the replay went elsewhere
            pts = np.vstack([pts, np.repeat(pts[-1:] if len(pts) else np.zeros((1, 3)), n_meas - len(pts), 0)])
        if not jacobian:
            return pts, None
        B_base = self.R0.T @ B_world
        H, dg_dm, dg_dB, dP = model.equilibrium_sensitivities(q, k, m, B_base, lengths)
        idx = np.arange(chain.n_total - n, chain.n_total)
        fraction = np.ones(n)
        fraction[0] = f  # the emerging base segment carries its share of the moment
        dm_seg = (dm_link[link_of[idx]] / self.S) * fraction[:, None, None]  # (n, 3, P)
        dB = np.zeros((3, self.n_params))
        dB[:, 3 * self.n_links:] = self.R0.T * MT
        rhs = dg_dm @ dm_seg.reshape(3 * n, -1) + dg_dB @ dB
        try:
            dq = -np.linalg.solve(H, rhs)
        except np.linalg.LinAlgError:
            dq = -np.linalg.lstsq(H, rhs, rcond=None)[0]
        J = np.einsum("pi,iaj,jk->pak", W, dP, dq) / MM
        if len(J) < n_meas:
            J = np.concatenate([J, np.zeros((n_meas - len(J), 3, self.n_params))])
        return pts, J
