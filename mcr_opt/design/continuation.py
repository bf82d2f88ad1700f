"""The default formulation, ``continuation``: design on the insertion the replay follows.

The paper's residual (``residual``) asks only that the desired shapes of the N design
steps be equilibria; FINDINGS 1-3 show why that is not enough: those equilibria are
often unstable, and between design steps the robot has to get from one to the next at
the rig's 1 mm increments. This formulation optimises what the rig executes and the
replay measures:

    variables   magnetization directions and one field per schedule row (1 mm);
    model       the quasi-static replay itself (:mod:`mcr_opt.simulate`) on the chain of
                S = link length / increment segments per link: every row's shape is the
                stable energy minimum reached by continuation from the previous row;
    residuals   link ends on the path points at every design step (weight 1); between
                design steps, the points one link length apart back from the tip on the
                path polyline at the same arc length (weight ``w_between``); field
                changes between rows (``field_step_mT`` costs as much as 1 mm); a
                hinge on every row's smallest Hessian eigenvalue below ``margin``
                (in units of the mean bending joint stiffness), so the designed
                equilibria keep a distance from the folds where the robot would snap.

Its exact Jacobian comes from the implicit-function theorem at each row's equilibrium,
dq/dtheta = -H^-1 dg/dtheta, with H the (positive definite) energy Hessian there, and,
for the eigenvalue hinge, d lambda/dtheta = d(v^T H v)/dtheta along the eigenvector v
(a CasADi function of the padded chain, built once per chain size). Each evaluation
costs one replay plus a few dense solves. A trust-region Gauss-Newton method
(scipy's bounded ``least_squares``) keeps every field component within the coil limit.
Because the model *is* the replay, a design's objective and its replay error are the same
numbers; a step that would make the robot jump branches shows up as a jump in the
residuals and is rejected by the trust region. It starts from the link-level design of
the paper's residual with a stability margin at every design step (an IPOPT NLP, see
:mod:`.residual`).
"""

from __future__ import annotations

from dataclasses import dataclass

from functools import lru_cache

import casadi as ca
import numpy as np
from scipy.optimize import least_squares

from .. import model, model_symbolic
from ..problem import Problem
from ..simulate.replay import ReplayResult, replay
from .magnetization import MagnetizationParam
from .multistart import chain_design
from .paths import path_points_base, path_points_world, polyline_point
from .schedule import per_row_schedule

MM = 1e-3


@dataclass
class RowDesign:
    directions: np.ndarray  # (N, 3) body-frame unit vectors
    row_fields_T: np.ndarray  # (rows, 3) world
    cost: float
    evaluations: int
    status: str
    replay: ReplayResult


class ContinuationDesign:
    """Residuals and exact Jacobian of a design, evaluated through the replay."""

    def __init__(self, problem: Problem, *, w_between: float = 0.3, field_step_mT: float = 1.5,
                 margin: float = 0.1, margin_weight: float = 10.0):
        robot = problem.robot
        self.problem = problem
        self.S = problem.segments_per_link
        self.rows = robot.n_links * self.S
        self.n_total = self.rows  # one row per segment: after the last, every segment is out
        self.profile = problem.profile
        n = robot.n_links
        self.n_mag = {"free": 3 * n, "planar": n}.get(self.profile, 0)
        self._fixed_directions = MagnetizationParam(problem).fixed  # tip_driven, fixed
        self.free_field = problem.fixed_field_T is None
        self.n_field = 3 * self.rows if self.free_field else 0
        self.n_theta = self.n_mag + self.n_field
        self.field_weight = 1.0 / (field_step_mT * 1e-3)
        self.path_world = path_points_world(problem)
        # targets per row: (point index on the free chain, world point, weight)
        P = path_points_base(problem)
        l, seg = robot.link_length_m, robot.link_length_m / self.S
        design_rows = {t * self.S for t in problem.design_step_list}
        final_only = problem.design_steps == "final"
        self.targets = []
        for r in range(1, self.rows + 1):
            weight = 1.0 if r in design_rows else (0.0 if final_only else w_between)
            rows_t = []
            if weight:
                s_r = r * seg
                arcs = [s_r - j * l for j in range(int(np.floor(s_r / l + 1e-9)) + 1)]
                arcs = [a for a in arcs if a > 1e-12]
                for a in arcs:
                    world = problem.base_origin_m + problem.base_rotation @ polyline_point(P, l, a)
                    rows_t.append((int(round(a / seg)), world, np.sqrt(weight / len(arcs))))
            self.targets.append(rows_t)
        self.margin, self.margin_weight = margin, margin_weight
        self.n_res = (sum(3 * len(t) for t in self.targets) + (3 * (self.rows - 1) if self.free_field else 0)
                      + self.rows)
        self._cache_key = None

    # ----------------------------------------------------------------- parameterisation
    def directions(self, theta) -> tuple[np.ndarray, list]:
        """(N,3) unit directions and per link d u / d theta_mag (3, n_mag)."""
        n = self.problem.robot.n_links
        tm = theta[:self.n_mag]
        if self.profile == "free":
            p = tm.reshape(n, 3)
            norms = np.linalg.norm(p, axis=1)
            u = p / norms[:, None]
            jac = []
            for i in range(n):
                J = np.zeros((3, self.n_mag))
                J[:, 3 * i:3 * i + 3] = (np.eye(3) - np.outer(u[i], u[i])) / norms[i]
                jac.append(J)
            return u, jac
        if self.profile == "planar":
            u = np.column_stack([np.cos(tm), np.zeros(n), np.sin(tm)])
            jac = []
            for i in range(n):
                J = np.zeros((3, self.n_mag))
                J[:, i] = [-np.sin(tm[i]), 0.0, np.cos(tm[i])]
                jac.append(J)
            return u, jac
        return self._fixed_directions, [np.zeros((3, 0))] * n

    def theta_from(self, directions, row_fields_T) -> np.ndarray:
        d = np.asarray(directions, dtype=float).reshape(-1, 3)
        parts = []
        if self.profile == "free":
            parts.append(d.reshape(-1))
        elif self.profile == "planar":
            parts.append(np.arctan2(d[:, 2], d[:, 0]))
        if self.free_field:
            parts.append(np.clip(np.asarray(row_fields_T) / self.problem.max_field_T, -1, 1).reshape(-1))
        return np.concatenate(parts) if parts else np.zeros(0)

    def row_fields(self, theta) -> np.ndarray:
        if self.free_field:
            return self.problem.max_field_T * theta[self.n_mag:].reshape(-1, 3)
        return np.tile(self.problem.fixed_field_T, (self.rows, 1))

    def bounds(self):
        lo = np.concatenate([np.full(self.n_mag, -np.inf), np.full(self.n_field, -1.0)])
        hi = np.concatenate([np.full(self.n_mag, np.inf), np.full(self.n_field, 1.0)])
        return lo, hi

    # ----------------------------------------------------------------- evaluation
    def evaluate(self, theta):
        """(residuals, Jacobian, replay) at theta; cached for least_squares' fun/jac pair."""
        key = theta.tobytes()
        if key == self._cache_key:
            return self._cache
        pr = self.problem
        robot = pr.robot
        u, du = self.directions(theta)
        fields = self.row_fields(theta)
        design = chain_design(pr, u)
        result = replay(design, per_row_schedule(pr, fields), self.S, self.path_world)
        R0 = pr.base_rotation
        S, n_total = self.S, self.n_total
        seg = robot.link_length_m / S
        m_mag = robot.link_moment_Am2 / S
        res = np.zeros(self.n_res)
        J = np.zeros((self.n_res, self.n_theta))
        i = 0
        k_bar = robot.mean_bending_stiffness
        stab = []  # (row, residual, gradient) of the eigenvalue hinge
        for r, (frame, targets) in enumerate(zip(result.frames, self.targets), start=1):
            near_fold = frame.min_hessian_eig < 2 * self.margin
            if not targets and not near_fold:
                continue
            links = np.arange(n_total - r, n_total) // S
            k = robot.joint_stiffness_table[links] * S
            m = m_mag * u[links]
            B_base = R0.T @ fields[r - 1]
            q = frame.joint_angles_rad
            H, dg_dm, dg_dB, dP = model.equilibrium_sensitivities(q, k, m, B_base, seg)
            dm_dtheta = np.vstack([m_mag * du[L] for L in links]) if self.n_mag else None  # (3r, n_mag)
            rhs = np.zeros((3 * r, self.n_theta))
            if self.n_mag:
                rhs[:, :self.n_mag] = dg_dm @ dm_dtheta
            if self.free_field:
                c = self.n_mag + 3 * (r - 1)
                rhs[:, c:c + 3] = dg_dB @ R0.T * pr.max_field_T
            try:
                dq = -np.linalg.solve(H, rhs)
            except np.linalg.LinAlgError:
                dq = -np.linalg.lstsq(H, rhs, rcond=None)[0]
            for col, world, w in targets:
                res[i:i + 3] = w * (frame.points_m[col] - world) / MM
                J[i:i + 3] = w * (R0 @ dP[col] @ dq) / MM
                i += 3
            if frame.min_hessian_eig < self.margin:
                stab.append((r, self._eigen_gradient(r, q, k, m, B_base, H, dq, dm_dtheta, k_bar)))
        if self.free_field:
            b = theta[self.n_mag:].reshape(-1, 3)
            scale = self.field_weight * pr.max_field_T
            res[i:i + b[1:].size] = (scale * (b[1:] - b[:-1])).reshape(-1)
            for r in range(self.rows - 1):
                for a in range(3):
                    J[i, self.n_mag + 3 * (r + 1) + a] = scale
                    J[i, self.n_mag + 3 * r + a] = -scale
                    i += 1
        i = self.n_res - self.rows
        for r, (lam, grad) in stab:
            res[i + r - 1] = self.margin_weight * (self.margin - lam)
            J[i + r - 1] = -self.margin_weight * grad
        self._cache_key, self._cache = key, (res, J, result)
        return self._cache

    def _eigen_gradient(self, r, q, k, m, B_base, H, dq, dm_dtheta, k_bar):
        """(lambda_min / k_bar, its gradient w.r.t. theta) at row r's equilibrium."""
        w, V = np.linalg.eigh(H)
        v = V[:, 0]
        n_total = self.n_total
        pad = lambda a, fill: np.vstack([np.asarray(a).reshape(-1, 3), np.full((n_total - r, 3), fill)]).reshape(-1)
        fn = _eigen_function(n_total)
        _, dc_dq, dc_dm, dc_dB = (np.array(o).reshape(-1) for o in fn(
            pad(q, 0.0), pad(m, 0.0), pad(k, 1.0), B_base, pad(v, 0.0)))
        grad = dc_dq[:3 * r] @ dq
        if self.n_mag:
            grad[:self.n_mag] += dc_dm[:3 * r] @ dm_dtheta
        if self.free_field:
            c = self.n_mag + 3 * (r - 1)
            grad[c:c + 3] += (dc_dB @ self.problem.base_rotation.T) * self.problem.max_field_T
        return w[0] / k_bar, grad / k_bar

    def optimise(self, directions, row_fields_T, max_evaluations: int = 60) -> RowDesign:
        """Trust-region Gauss-Newton from a start design."""
        theta0 = self.theta_from(directions, row_fields_T)
        lo, hi = self.bounds()
        theta0 = np.clip(theta0, lo, hi)
        if self.n_theta == 0:
            _, _, result = self.evaluate(theta0)
            return RowDesign(*self.directions(theta0)[:1], self.row_fields(theta0), 0.0, 1, "nothing to design", result)
        sol = least_squares(lambda t: self.evaluate(t)[0], theta0, jac=lambda t: self.evaluate(t)[1],
                            bounds=(lo, hi), method="trf", x_scale="jac", max_nfev=max_evaluations,
                            ftol=1e-6, xtol=1e-8, gtol=1e-8)
        _, _, result = self.evaluate(sol.x)
        u, _ = self.directions(sol.x)
        return RowDesign(u, self.row_fields(sol.x), float(sol.cost), int(sol.nfev), str(sol.message), result)


@lru_cache(maxsize=None)
def _eigen_function(n: int) -> ca.Function:
    """c = v^T H v and its gradients w.r.t. (q, m, B) for an n-segment chain.

    Shorter chains are evaluated padded (q = m = v = 0 past their end), so one
    Function serves every row; with v a unit eigenvector of H, c is the eigenvalue and
    its gradient that of the eigenvalue (a simple one).
    """
    q = ca.SX.sym("q", 3 * n)
    m = ca.SX.sym("m", 3 * n)
    k = ca.SX.sym("k", 3 * n)
    B = ca.SX.sym("B", 3)
    v = ca.SX.sym("v", 3 * n)
    U, _ = model_symbolic.symbolic_chain(q, m, k, B, [1.0] * n)
    c = ca.dot(v, ca.jtimes(ca.gradient(U, q), q, v))
    return ca.Function("eigen_directional", [q, m, k, B, v],
                       [c, ca.gradient(c, q), ca.gradient(c, m), ca.gradient(c, B)],
                       ["q", "m", "k", "B", "v"], ["c", "dc_dq", "dc_dm", "dc_dB"])
