"""The paper's formulation: minimise the Eq. 2 residual over all design steps.

Variables: the magnetization directions and one field per design step (world frame,
scaled by the coil limit, so every component lies in [-1, 1]). Objective:
sum_t |lambda_t / k_bar|^2, with lambda_t = J^T tau - K q evaluated at the desired joint
angles of step t (links N-t .. N-1 out, matching path joints 0 .. t-1).

With ``stability_margin`` set, each design step also requires the scaled energy Hessian
minus margin*I to be positive semidefinite, as H/k_bar - margin*I = L L^T with L lower
triangular (FINDINGS 2): cheap at the link level, and the start for ``continuation``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .. import model, model_symbolic
from ..problem import Problem
from .magnetization import MagnetizationParam

IPOPT_DEFAULTS = {"print_level": 0, "max_iter": 500, "tol": 1e-9, "acceptable_tol": 1e-6,
                  "sb": "yes", "mu_strategy": "adaptive"}


def ipopt_options(problem: Problem, **ours) -> dict:
    """Our defaults, then the problem's ``[solver] options`` over them, unchanged."""
    return {"ipopt": {**IPOPT_DEFAULTS, **ours, **problem.ipopt_options}, "print_time": False}


@dataclass
class StepDesign:
    """A design at the link level: directions (N,3) and world fields per design step."""

    directions: np.ndarray
    step_fields_T: np.ndarray  # (len(design steps), 3)
    objective: float
    success: bool
    iterations: int
    status: str


class ResidualNLP:
    """Built once per problem (and margin); solved from many starts."""

    def __init__(self, problem: Problem, stability_margin: float | None = None):
        robot = problem.robot
        self.problem = problem
        self.mag = MagnetizationParam(problem)
        self.steps = problem.design_step_list
        self.margin = stability_margin
        n, t_count = robot.n_links, len(self.steps)
        self.k_bar = robot.mean_bending_stiffness
        R0 = problem.base_rotation

        p = ca.SX.sym("u", self.mag.n_vars)
        free_field = problem.fixed_field_T is None
        b = ca.SX.sym("b", 3 * t_count if free_field else 0)
        m_all = robot.link_moment_Am2 * self.mag.directions(p)
        k_all = robot.joint_stiffness_table.reshape(-1)
        q_path = problem.path_joint_angles_rad
        J = 0
        cons = list(self.mag.unit_constraints(p))
        chol_vars, self._chol_slices = [], []
        offset = self.mag.n_vars + b.numel()
        for idx, t in enumerate(self.steps):
            fns = model_symbolic.chain_functions(t)
            B_world = problem.max_field_T * b[3 * idx:3 * idx + 3] if free_field else ca.DM(problem.fixed_field_T)
            B_base = ca.mtimes(R0.T, B_world)
            args = (q_path[:t].reshape(-1), m_all[3 * (n - t):], k_all[3 * (n - t):], B_base)
            lam = fns["residual"](*args) / self.k_bar
            J += ca.sumsqr(lam)
            if stability_margin is not None:
                H = fns["hessian"](*args) / self.k_bar
                d = 3 * t
                L = ca.SX.sym(f"L{t}", d * (d + 1) // 2)
                Lm = ca.SX.zeros(d, d)
                pos = 0
                for i in range(d):
                    for j in range(i + 1):
                        Lm[i, j] = L[pos]
                        pos += 1
                resid = H - stability_margin * ca.SX.eye(d) - ca.mtimes(Lm, Lm.T)
                cons += [resid[i, j] for i in range(d) for j in range(i + 1)]
                chol_vars.append(L)
                self._chol_slices.append((offset, offset + L.numel(), d))
                offset += L.numel()
        x = ca.vertcat(p, b, *chol_vars)
        self.n_x = x.numel()
        self.n_field = b.numel()
        g = ca.vertcat(*cons) if cons else ca.SX(0, 1)
        self.solver = ca.nlpsol("residual", "ipopt", {"x": x, "f": J, "g": g},
                                ipopt_options(problem))
        self.lbx = -np.inf * np.ones(self.n_x)
        self.ubx = np.inf * np.ones(self.n_x)
        self.lbx[:self.mag.n_vars + self.n_field] = -1.0
        self.ubx[:self.mag.n_vars + self.n_field] = 1.0

    def start(self, unit_sample: np.ndarray) -> np.ndarray:
        """x0 from uniform samples in [0,1)^d (d = :meth:`sample_dim`)."""
        nu = 2 * self.mag.n if self.mag.n_vars else 0
        p0 = self.mag.random_start(unit_sample[:nu]) if nu else np.zeros(0)
        b0 = 2 * unit_sample[nu:nu + self.n_field] - 1
        x0 = np.zeros(self.n_x)
        x0[:self.mag.n_vars] = p0
        x0[self.mag.n_vars:self.mag.n_vars + self.n_field] = b0
        for lo, hi, d in self._chol_slices:
            x0[lo:hi] = _identity_lower(d)
        return x0

    @property
    def sample_dim(self) -> int:
        return (2 * self.mag.n if self.mag.n_vars else 0) + self.n_field

    def solve(self, x0: np.ndarray) -> StepDesign:
        sol = self.solver(x0=x0, lbx=self.lbx, ubx=self.ubx, lbg=0, ubg=0)
        stats = self.solver.stats()
        x = np.array(sol["x"]).reshape(-1)
        return StepDesign(self.directions(x), self.step_fields(x), float(sol["f"]),
                          bool(stats["success"]), int(stats.get("iter_count", -1)),
                          str(stats["return_status"]))

    def directions(self, x) -> np.ndarray:
        return np.asarray(self.mag.directions(x[:self.mag.n_vars])).reshape(-1, 3)

    def step_fields(self, x) -> np.ndarray:
        if self.problem.fixed_field_T is not None:
            return np.tile(self.problem.fixed_field_T, (len(self.steps), 1))
        b = x[self.mag.n_vars:self.mag.n_vars + self.n_field]
        return self.problem.max_field_T * b.reshape(-1, 3)


def _identity_lower(d: int) -> np.ndarray:
    return np.array([1.0 if i == j else 0.0 for i in range(d) for j in range(i + 1)])


def step_diagnostics(problem: Problem, directions, step_fields_T):
    """Per design step: |lambda| per joint [N m] and min Hessian eigenvalue / k_bar."""
    robot = problem.robot
    n = robot.n_links
    m_all = robot.link_moment_Am2 * np.asarray(directions).reshape(-1, 3)
    k_all = robot.joint_stiffness_table
    out = []
    for t, B in zip(problem.design_step_list, step_fields_T):
        q = problem.path_joint_angles_rad[:t]
        B_base = problem.base_rotation.T @ np.asarray(B)
        _, grad, H = model.energy_derivatives(q, k_all[n - t:], m_all[n - t:], B_base)
        lam = -grad.reshape(-1, 3)
        out.append({"inserted_links": t, "field_T": np.asarray(B),
                    "joint_angles_desired_rad": q,
                    "residual_Nm": np.linalg.norm(lam, axis=1),
                    "min_hessian_eig": float(np.linalg.eigvalsh(H)[0]) / robot.mean_bending_stiffness})
    return out
