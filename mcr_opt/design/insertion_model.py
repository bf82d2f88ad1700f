"""The whole quasi-static insertion as a function of the design, with exact derivatives.

For design variables theta = (p, b) (magnetization, :mod:`.magnetization`; fields,
:mod:`.fields`) the model replays the rig's schedule on the chain of S = link length /
increment segments per link (the replay's own resolution: design on the chain you
verify on), under one or more rig conditions (:mod:`mcr_opt.rig_conditions`). Every row's
shape is the stable equilibrium that continuation reaches from the previous row, which
is the branch the real robot follows; no formulation that treats the row equilibria as
free unknowns can guarantee that (it may land on another root of the same equations).

What it returns, per condition:

- ``residuals``: link ends on the path points at every design step (weight 1) and,
  between design steps, the points one link length apart back from the tip on the path
  polyline (weight ``w_between``: follow-the-leader, the body should slide along the
  duct), in mm;
- ``softness``: every row's stability as a spectral penalty (:mod:`.stability`): the sum
  over the Hessian's eigenvalues below twice the margin of ((2 margin - lambda) /
  margin)^3, twice differentiable also where eigenvalues cross, so ``softness <= 1``
  keeps every eigenvalue at or above the margin;
- ``jump``: per row, the soft maximum over the joints that were already out of the
  squared joint-angle change from the previous row [rad^2]: never below the largest, so a
  bound on it bounds every joint's change (a max-norm, not an average over a link, which a
  snap of one segment could pass); a snap onto another branch is a jump. The segment that
  has just emerged is left out: it has no previous angle, and in a strong field it bends
  from straight by 10 deg in its first row (the free-space bend) without any snap;
- ``clear`` (with a designed ``[lumen]``): per row, a soft minimum over the free chain's
  segment ends of the room each has left, ``A - d`` [mm]: d its distance from the
  lumen's centerline (:mod:`mcr_opt.lumen`),
  A the offset it may have there (:meth:`mcr_opt.lumen.Lumen.allowed_offset_m`: the
  lumen radius less the robot's radius and the margin). The soft minimum
  ``m - tau log sum exp(-(c_j - m) / tau)`` (m the minimum, tau = ``CLEAR_TAU_MM``) is
  smooth and never above the minimum, so ``clear >= 0`` keeps every point in.

Derivatives are exact, by the implicit-function theorem at each row's equilibrium
g(q*, theta) = 0: dq*/dtheta = -H^-1 dg/dtheta, with H the (positive definite) Hessian.
The softness's gradient is sum_i psi'(lambda_i) v_i^T dH v_i over the eigenpairs it counts
(CasADi, :func:`.stability.spectral_gradients`), chained through dq*/dtheta like the points. The rig condition enters as the
applied field A B + offset, scaled stiffness and the order of a row's two operations;
the sensitivities hold at each row's final equilibrium whatever the order was.

Gravity (the problem's ``[environment]``, docs/conventions.md "Gravity") is part of the
replayed equilibria and of every Hessian (H and its eigenvalues); the load depends on no
design variable, so dg/dtheta is unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import model
from ..rig_conditions import NOMINAL, base_pose_matrix
from ..replay.chain import ReplayResult, new_evaluator, replay
from .chain import chain_design
from .stability import softness, spectral_gradients
from ..model import polyline_point
from .paths import path_points_base, path_points_world

MM = 1e-3
CLEAR_TAU_MM = 0.02  # the clearance soft minimum's temperature: at most tau ln(n) (0.08 mm at 50) below the minimum
# The top of the band of eigenvalues the softness counts, as a multiple of the margin: an
# eigenvalue at the margin scores 1, one at the top 0 (smoothly, C^2), so a row enters the
# constraint once its smallest eigenvalue is within one margin of it, and the many rows far
# from any fold cost nothing.
STABILITY_BAND = 2.0
# The jumps' soft-maximum temperature [rad^2]: 1/20 of the square of a 4 deg change, so the
# soft maximum is within tau ln(joints) of the largest squared change and smooth.
JUMP_TAU_RAD2 = np.radians(4.0) ** 2 / 20


@dataclass
class ConditionEval:
    """The model's values (and Jacobians, when asked) under one rig condition."""

    residuals: np.ndarray  # (n_res,) [mm]
    softness: np.ndarray  # (rows,) the Hessian's spectral penalty (:mod:`.stability`): <= 1 keeps every eigenvalue >= the margin
    jump: np.ndarray  # (n_jump,) per row 2.., soft maximum over its joints of the squared change from the previous row [rad^2]
    replay: ReplayResult
    max_jump_rad: float = 0.0  # the largest change of any joint from one row to the next
    linearisation: tuple = ()  # what the Jacobians are computed from, kept so that they can follow the values
    J_residuals: np.ndarray | None = None  # (n_res, n_theta)
    J_softness: np.ndarray | None = None  # (rows, n_theta)
    J_jump: np.ndarray | None = None  # (n_jump, n_theta)
    clear: np.ndarray | None = None  # (rows,) soft-min room left in the lumen [mm], with a designed lumen
    J_clear: np.ndarray | None = None  # (rows, n_theta)


class InsertionModel:
    """Replay + sensitivities of a design over the whole insertion, per rig condition."""

    def __init__(self, problem, profile, fields, conditions=(NOMINAL,), *, w_between: float = 0.3,
                 margin: float = 0.1, lumen: bool = True):
        robot = problem.robot
        self.problem, self.profile, self.fields = problem, profile, fields
        self.conditions = tuple(conditions)
        self.S = problem.segments_per_link
        self.rows = fields.rows
        self.n_total = robot.n_links * self.S
        self.n_p, self.n_b = profile.n_vars, fields.n_vars
        self.n_theta = self.n_p + self.n_b
        self.margin = margin
        self.path_world = path_points_world(problem)
        self.k_bar = robot.mean_bending_stiffness
        self.weight_world = problem.environment.weight_N_per_m(robot.diameter_m) if hasattr(
            problem, "environment") else np.zeros(3)
        self.gravity = bool(np.any(self.weight_world))
        self.targets = self._targets(w_between)
        # every row's soft maximum of its joints' squared changes from the previous row, rows 2..
        self.n_jump = max(self.rows - 1, 0)
        self.band_top = STABILITY_BAND * margin * self.k_bar  # [N m/rad]: the softness counts the eigenvalues below
        self.n_res = sum(3 * len(t) for t in self.targets)
        # the tube of allowed centerline offsets (world frame), with a lumen designed for
        self.allowed = (problem.lumen.allowed_tube(self.path_world, robot.diameter_m / 2)
                        if lumen and problem.lumen is not None and problem.lumen.designed else None)
        self.n_clear = self.rows if self.allowed is not None else 0
        self._cache: dict = {}

    def _targets(self, w_between):
        """Per row: (point index on the free chain, world target, weight)."""
        pr = self.problem
        P = path_points_base(pr)
        design_rows = {t * self.S for t in pr.design_step_list}
        final_only = pr.design_steps == "final"
        return [row_targets(pr, P, r, self.S, 1.0 if r in design_rows else (0.0 if final_only else w_between))
                for r in range(1, self.rows + 1)]

    # ----------------------------------------------------------------- pieces of theta
    def split(self, theta):
        theta = np.asarray(theta, dtype=float).reshape(-1)
        return theta[:self.n_p], theta[self.n_p:]

    def directions(self, theta) -> np.ndarray:
        """Unit body-frame directions (N, 3) of a design."""
        return self.profile.unit_directions(self.split(theta)[0])[0]

    def schedule(self, theta):
        return self.fields.schedule(self.split(theta)[1])

    # ----------------------------------------------------------------- evaluation
    def evaluate(self, theta, condition_index: int = 0, jacobian: bool = False) -> ConditionEval:
        """Values (and Jacobians) under one condition; cached per theta."""
        key = (np.asarray(theta, dtype=float).tobytes(), condition_index)
        hit = self._cache.get(key)
        if hit is not None and (hit.J_residuals is not None or not jacobian):
            return hit
        if hit is not None:  # the values are there (a line search's accepted point): add the Jacobians only
            self._jacobians(hit, *hit.linearisation)
            return hit
        if len(self._cache) > 4 * len(self.conditions):
            self._cache.clear()
        ev = self._evaluate(np.asarray(theta, dtype=float), self.conditions[condition_index], jacobian)
        self._cache[key] = ev
        return ev

    def _evaluate(self, theta, cond, jacobian):
        pr = self.problem
        p, b = self.split(theta)
        u, du_dp = self.profile.unit_directions(p)
        design = chain_design(pr, u)
        result = replay(design, self.fields.schedule(b), self.S, self.path_world, condition=cond)
        frames = result.frames
        res = path_residuals(frames, self.targets, self.n_res)
        # the joints that were out in the previous row (the segment that has just emerged at
        # the base has no previous angle: it bends from straight under the field it meets)
        deltas = [(frames[r - 1].joint_angles_rad - _emerged(frames[r - 2].joint_angles_rad, r)).reshape(-1)[3:]
                  for r in range(2, self.rows + 1)]
        jump_soft = [_soft_max(d ** 2, JUMP_TAU_RAD2) for d in deltas]
        u, du_dp = _as_built(u, du_dp, cond)  # the moments the condition's robot really has
        rows = self._row_inputs(frames, u, cond)
        chain = new_evaluator()
        hessians = [chain.derivatives(q, k, m, B, *self._gravity_extra(len(q), cond))[2]
                    for (_, k, m, B, q) in rows]
        # the frames' smallest eigenvalues are in the replayed design's own k_bar
        spectra = [softness(H, self.margin * self.k_bar, self.band_top, lowest=f.min_hessian_eig * design.k_bar)
                   for H, f in zip(hessians, frames)]
        ev = ConditionEval(res, np.array([c for c, _, _ in spectra]), np.array([v for v, _ in jump_soft]), result,
                           max_jump_rad=max((float(np.max(np.abs(d))) for d in deltas), default=0.0))
        if self.allowed is not None:
            ev.clear = np.array([_soft_min(self._room(f.points_m[1:])[0])[0] for f in frames])
        ev.linearisation = (u, du_dp, cond, rows, hessians, spectra, [(d, w) for d, (_, w) in zip(deltas, jump_soft)])
        if jacobian:
            self._jacobians(ev, *ev.linearisation)
        return ev

    def _base_rotation(self, cond) -> np.ndarray:
        """World <- base of the robot as it really sits under a condition (its base-pose error)."""
        return self.problem.base_rotation @ base_pose_matrix(cond.base_rotation_rad)

    def _row_inputs(self, frames, u, cond) -> list:
        """Per row, as the replay had it: (links out, joint stiffness k (r, 3), moments m (r, 3),
        base-frame field B, joint angles q (r, 3))."""
        robot = self.problem.robot
        R0 = self._base_rotation(cond)
        m_mag = robot.link_moment_Am2 / self.S
        out = []
        for r, frame in enumerate(frames, start=1):
            links = np.arange(self.n_total - r, self.n_total) // self.S
            k = robot.joint_stiffness_table[links] * self.S * cond.stiffness_scale
            out.append((links, k, m_mag * u[links], R0.T @ cond.applied_field(frame.field_T),
                        np.asarray(frame.joint_angles_rad, dtype=float).reshape(-1, 3)))
        return out

    def _gravity_extra(self, r: int, cond) -> tuple:
        """``()``, or the gravity terms ``((n (r, 3), w (3)),)`` (base frame) of a row with r segments out."""
        if not self.gravity:
            return ()
        seg = self.problem.robot.link_length_m / self.S
        return ((model.gravity_moments(np.full(r, seg)), self._base_rotation(cond).T @ self.weight_world),)

    def _jacobians(self, ev: ConditionEval, u, du_dp, cond, rows, hessians, spectra, jumps):
        robot = self.problem.robot
        S, n_theta = self.S, self.n_theta
        R0 = self._base_rotation(cond)
        seg = robot.link_length_m / S
        m_mag = robot.link_moment_Am2 / S
        A = cond.field_matrix
        J_res = np.zeros((self.n_res, n_theta))
        J_softness = np.zeros((self.rows, n_theta))
        J_jump = np.zeros((self.n_jump, n_theta))
        J_clear = np.zeros((self.n_clear, n_theta)) if self.allowed is not None else None
        i = 0
        dq_prev = None
        softness_grads = spectral_gradients(self.n_total, self.gravity, rows, spectra,
                                            lambda r: self._gravity_extra(r, cond))
        for r, (frame, targets, (links, k, m, B_base, q), H, (ds_dq, ds_dm, ds_dB)) in enumerate(
                zip(ev.replay.frames, self.targets, rows, hessians, softness_grads), start=1):
            dm_dtheta = np.zeros((3 * r, n_theta))
            if self.n_p:
                dm_dtheta[:, :self.n_p] = m_mag * du_dp[links].reshape(-1, self.n_p)
            dB_dtheta = np.zeros((3, n_theta))
            if self.n_b:
                dB_dtheta[:, self.n_p:] = R0.T @ A @ self.fields.T[3 * (r - 1):3 * r]
            axes, rots = model.elementary_frames(q)
            M = model._moment_terms(q, m, B_base, frames=(axes, rots))[1]
            rhs = _gradient_sensitivity(axes, rots, M, B_base, dm_dtheta, dB_dtheta)
            dq = -np.column_stack([H.solve(rhs[:, c]) for c in range(n_theta)]) if n_theta else rhs
            points = model.points_from_rotations(rots, seg)
            for col, world, w in targets:
                J_res[i:i + 3] = w * (R0 @ _point_sensitivity(axes, points, col, dq)) / MM
                i += 3
            J_softness[r - 1] = ds_dq @ dq + ds_dm @ dm_dtheta + ds_dB @ dB_dtheta
            if J_clear is not None:
                room, grad_world = self._room(frame.points_m[1:])
                weights = _soft_min(room)[1]
                J_clear[r - 1] = _weighted_point_gradient(axes, points, (weights[:, None] * grad_world) @ R0, dq) / MM
            if dq_prev is not None:  # d(soft max of delta^2): 2 delta . (this row's dq - the previous row's, shifted)
                delta, weights = jumps[r - 2]
                d_delta = (dq - np.vstack([np.zeros((3 * r - len(dq_prev), n_theta)), dq_prev]))[3:]
                J_jump[r - 2] = (2.0 * weights * delta) @ d_delta
            dq_prev = dq
        ev.J_residuals, ev.J_softness, ev.J_jump = J_res, J_softness, J_jump
        ev.J_clear = J_clear


    def _room(self, points_world):
        """(room A - d per point [mm], its gradient in the point [per m], world frame)."""
        pr = self.allowed.project(points_world)
        return (pr.radius - pr.distance) / MM, pr.radius_gradient - pr.normal


def _as_built(u, du_dp, cond):
    """(per-link moment directions x factors of the robot a condition builds, their
    derivative in the profile's parameters): the design's own where the condition has no
    fabrication error (:class:`mcr_opt.rig_conditions.FabricationError`)."""
    if not cond.has_fabrication_error:
        return u, du_dp
    fab = cond.built(len(u))
    built = fab.moments(u)  # (u may carry a moment ratio: an as-built profile's)
    d_built = fab.factors[:, None, None] * np.einsum("nij,njp->nip", fab.direction_jacobian(u), du_dp)
    return built, d_built


def _soft_max(c, tau: float):
    """(the soft maximum of c, its weights d/dc_j): ``m + tau log sum exp((c - m) / tau)``,
    never below the maximum."""
    m, w = _soft_min(-np.asarray(c), tau)
    return -m, w


def _soft_min(c, tau: float = CLEAR_TAU_MM):
    """(the soft minimum of c, its weights d/dc_j): ``m - tau log sum exp(-(c - m) / tau)``."""
    m = float(np.min(c))
    e = np.exp(-(c - m) / tau)
    total = float(np.sum(e))
    return m - tau * np.log(total), e / total


def _weighted_point_gradient(axes, points, g, dq) -> np.ndarray:
    """sum_j g_j . d p_j / d theta (n_theta,) over the points j = 1..n, g (n, 3), in O(n n_theta):
    d p_j = sum_(e proximal to j) (w_e x (p_j - o_e)) dq_e, so the coefficient of dq_e is
    w_e . (sum_(j > seg(e)) p_j x g_j) - (w_e x o_e) . (sum_(j > seg(e)) g_j)."""
    n = len(points) - 1
    pg = np.zeros((n + 1, 3))
    gg = np.zeros((n + 1, 3))
    pg[1:] = model._cross(points[1:], g)
    gg[1:] = g
    seg = np.repeat(np.arange(n), 3) + 1
    pg_d = np.cumsum(pg[::-1], axis=0)[::-1][seg]
    gg_d = np.cumsum(gg[::-1], axis=0)[::-1][seg]
    origins = points[seg - 1]
    coef = np.einsum("ej,ej->e", axes, pg_d) - np.einsum("ej,ej->e", model._cross(axes, origins), gg_d)
    return coef @ dq


def row_targets(problem, path_base, n_free: int, S: int, weight: float) -> list:
    """Follow-the-leader targets of a chain with ``n_free`` segments out: (free point
    index, world target, weight) for the tip and every link length back from it, each on
    the path (its base-frame link points ``path_base``) at the same arc length; the
    weights share ``weight`` (none at weight 0)."""
    if not weight or n_free == 0:
        return []
    l = problem.robot.link_length_m
    seg = l / S
    idx = list(range(n_free, 0, -S))
    return [(i, problem.base_origin_m + problem.base_rotation @ polyline_point(path_base, l, i * seg),
             np.sqrt(weight / len(idx))) for i in idx]


def link_slices(n_free: int, S: int, n_links: int) -> list[slice]:
    """Free-chain segment slices (base first) of each link that is out, with ``n_free``
    segments of ``n_links`` links of S segments out."""
    first = n_links * S - n_free  # robot segment index of the free chain's base segment
    return [slice(max(link * S, first) - first, (link + 1) * S - first) for link in range(first // S, n_links)]


def path_residuals(frames, targets, n_res: int) -> np.ndarray:
    """The weighted point residuals [mm] of replayed ``frames`` against their ``targets``
    (per frame: (point column, world point, weight)), stacked frame by frame."""
    res = np.zeros(n_res)
    i = 0
    for frame, row_targets in zip(frames, targets):
        for col, world, w in row_targets:
            res[i:i + 3] = w * (frame.points_m[col] - world) / MM
            i += 3
    return res


def _gradient_sensitivity(axes, rots, M, B, dm_dtheta, dB_dtheta) -> np.ndarray:
    """d g / d theta at fixed joint angles (3n, n_theta), for g = dU/dq, in O(n n_theta);
    ``M`` the distal moment sums per elementary joint (``model._moment_terms``).

    The magnetic torque about elementary axis w_e is tau_e = (B x w_e) . sum_{i >= seg(e)} R_i m_i
    = B . (w_e x M_e), so with W_i = R_i dm_i/dtheta summed from the tip,
    d tau_e = (B x w_e) . S_seg(e) + (w_e x M_e) . dB, and dg = -d tau.
    """
    n = len(rots)
    W = np.einsum("nij,njt->nit", rots, dm_dtheta.reshape(n, 3, -1))
    suffix = np.repeat(np.cumsum(W[::-1], axis=0)[::-1], 3, axis=0)  # (3n, 3, n_theta)
    bw = model._cross(B, axes)
    d_tau = np.einsum("ea,eat->et", bw, suffix) + model._cross(axes, M) @ dB_dtheta
    return -d_tau


def _point_sensitivity(axes, points, col: int, dq) -> np.ndarray:
    """d p_col / d theta (3, n_theta) from dq/dtheta: d p_j = sum_e (w_e x (p_j - o_e)) dq_e
    over the elementary joints proximal to point j (o_e the origin of joint e's segment)."""
    joints = 3 * col
    if joints == 0:
        return np.zeros((3, dq.shape[1]))
    origins = np.repeat(points[:col], 3, axis=0)
    lever = model._cross(axes[:joints], points[col] - origins)  # (joints, 3)
    return lever.T @ dq[:joints]


def _emerged(q_prev, n_now: int) -> np.ndarray:
    """The previous row's angles with the segments that emerged since at zero (base first)."""
    q_prev = np.asarray(q_prev).reshape(-1, 3)
    return np.vstack([np.zeros((n_now - len(q_prev), 3)), q_prev])
