"""The paper's formulation, ``residual``: minimise the Eq. 2 residual over all design steps.

Variables: the magnetization (:mod:`.magnetization`) and one field per design step
(:class:`.fields.Steps`; the paper's five field steps, each component scaled by the coil
limit). Objective: sum_t |lambda_t / k_bar|^2, with lambda_t = J^T tau - K q at the
desired joint angles of step t (links N-t .. N-1 out, matching path joints 0 .. t-1).
The rows between design steps follow the linear interpolation of the schedule.

With ``stability_margin`` set, each design step also requires the scaled energy Hessian
minus margin*I to be positive semidefinite, as H/k_bar - margin*I = L L^T with L lower
triangular: cheap at the link level, and the start of the ``insertion`` formulation.
It only asks that the desired shapes be (stable) equilibria; whether the rig's 1 mm rows
get from one to the next on that branch is what ``insertion`` adds.
"""

from __future__ import annotations

import sys
from functools import lru_cache

import casadi as ca
import numpy as np

from .. import model, model_symbolic
from . import nlp_cache
from .affine import affine
from .fields import FixedField, Steps
from .formulation import DesignResult, Formulation
from .magnetization import profile_for
from .solver_options import ipopt_options


@lru_cache(maxsize=None)
def _source_digest() -> str:
    """The code the residual NLP is built from (a key part of its disk cache)."""
    return nlp_cache.source_digest(*(sys.modules[name] for name in (
        __name__, model_symbolic.__name__, affine.__module__, Steps.__module__, profile_for.__module__,
        ipopt_options.__module__)))


class ResidualNLP:
    """The link-level NLP, built once per problem (and margin), solved from many starts."""

    def __init__(self, problem, stability_margin: float | None = None):
        robot = problem.robot
        self.problem = problem
        self.profile = profile_for(problem)
        self.fields = FixedField(problem) if problem.fixed_field_T is not None else Steps(problem)
        self.steps = problem.design_step_list
        self.margin = stability_margin
        n, S = robot.n_links, problem.segments_per_link
        self.k_bar = robot.mean_bending_stiffness
        R0 = problem.base_rotation
        options = ipopt_options(problem)

        # the Cholesky factor variables of the stability constraints follow p and b
        self._chol_slices = []
        offset = self.profile.n_vars + self.fields.n_vars
        if stability_margin is not None:
            for t in self.steps:
                d = 3 * t
                self._chol_slices.append((offset, offset + d * (d + 1) // 2, d))
                offset += d * (d + 1) // 2
        self.n_x = offset

        def build() -> ca.Function:
            p = ca.SX.sym("p", self.profile.n_vars)
            b = ca.SX.sym("b", self.fields.n_vars)
            m_all = robot.link_moment_Am2 * self.profile.directions(p)
            k_all = robot.joint_stiffness_table.reshape(-1)
            q_path = problem.path_joint_angles_rad
            J = 0
            cons = list(self.profile.unit_residuals(p))
            chol_vars = []
            for t in self.steps:
                fns = model_symbolic.chain_functions(t)
                B_base = affine(R0.T, self.fields.fields_at_rows(b, [t * S]))
                args = (q_path[:t].reshape(-1), m_all[3 * (n - t):], k_all[3 * (n - t):], B_base)
                J += ca.sumsqr(fns["residual"](*args) / self.k_bar)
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
            x = ca.vertcat(p, b, *chol_vars)
            assert x.numel() == self.n_x
            g = ca.vertcat(*cons) if cons else ca.SX(0, 1)
            return ca.nlpsol("residual", "ipopt", {"x": x, "f": J, "g": g}, options)

        # built once per problem shape on this machine, then loaded (mcr_opt/design/nlp_cache.py)
        self.solver = nlp_cache.cached_function(
            {"kind": "residual_nlp", "source": _source_digest(), "robot": robot, "profile": problem.profile,
             "profile_class": type(self.profile).__name__, "fixed_directions": problem.fixed_directions,
             "max_field_T": problem.max_field_T, "fixed_field_T": problem.fixed_field_T,
             "fields_class": type(self.fields).__name__,
             "path_joint_angles_rad": problem.path_joint_angles_rad, "design_steps": problem.design_steps,
             "increment_m": problem.increment_m, "base_rotation": problem.base_rotation,
             "stability_margin": stability_margin, "options": options}, build)
        n_box = self.profile.n_vars + self.fields.n_vars
        self.lbx = np.full(self.n_x, -np.inf)
        self.ubx = np.full(self.n_x, np.inf)
        self.lbx[:n_box], self.ubx[:n_box] = -1.0, 1.0

    @property
    def sample_dim(self) -> int:
        return self.profile.sample_dim + self.fields.sample_dim

    def start(self, unit_sample: np.ndarray) -> np.ndarray:
        """x0 from uniform samples in [0, 1)^sample_dim."""
        nu = self.profile.sample_dim
        x0 = np.zeros(self.n_x)
        x0[:self.profile.n_vars] = self.profile.random_start(unit_sample[:nu])
        x0[self.profile.n_vars:self.profile.n_vars + self.fields.n_vars] = \
            self.fields.random_start(unit_sample[nu:nu + self.fields.n_vars])
        for lo, hi, d in self._chol_slices:
            x0[lo:hi] = [1.0 if i == j else 0.0 for i in range(d) for j in range(i + 1)]
        return x0

    def solve(self, x0: np.ndarray):
        """(p, b, objective, success, iterations, status) from one start."""
        sol = self.solver(x0=x0, lbx=self.lbx, ubx=self.ubx, lbg=0, ubg=0)
        stats = self.solver.stats()
        x = np.array(sol["x"]).reshape(-1)
        n_p, n_b = self.profile.n_vars, self.fields.n_vars
        return (x[:n_p], x[n_p:n_p + n_b], float(sol["f"]), bool(stats["success"]),
                int(stats.get("iter_count", -1)), str(stats["return_status"]))


class ResidualFormulation(Formulation):
    """The paper's objective alone (Eq. 2 at the design steps), solved by IPOPT."""

    name, solver, default_starts, default_budget = "residual", "ipopt", 32, 500

    def __init__(self, problem, conditions=None):  # the paper's objective: nominal only
        super().__init__(problem)
        self.nlp = ResidualNLP(problem)
        self.fields, self.profile = self.nlp.fields, self.nlp.profile

    @property
    def sample_dim(self) -> int:
        return self.nlp.sample_dim

    def start(self, unit_sample):
        return self.nlp.start(unit_sample)

    def solve(self, start) -> DesignResult:
        p, b, f, ok, iters, status = self.nlp.solve(start)
        return DesignResult(self.profile.directions_array(p), self.fields.schedule(b), ok, status, f, iters)


def step_diagnostics(problem, directions, step_fields_T):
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
