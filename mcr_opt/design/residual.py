"""The paper's formulation, ``residual``: minimise the Eq. 2 residual over all design steps.

Variables: the magnetization (:mod:`.magnetization`) and one field per design step
(:class:`.fields.Steps`; the paper's five field steps, each component scaled by the coil
limit). Objective: sum_t |lambda_t / k_bar|^2, with lambda_t = J^T tau - K q at the
desired joint angles of step t (links N-t .. N-1 out, matching path joints 0 .. t-1).
The rows between design steps follow the linear interpolation of the schedule.

With ``stability_margin`` set, each design step also requires the energy Hessian's
smallest eigenvalue to be at least margin * k_bar (k_bar the mean bending joint stiffness,
the zero-field eigenvalue of the link chain): every LDL^T pivot of H - margin k_bar I at
least ``PIVOT_FLOOR`` (Sylvester's law of inertia), the O(n) pivot recursion carried as
lifted unknowns and polynomial equalities
(:func:`mcr_opt.model_symbolic.lifted_pivot_residuals`; no factor variables). That is the
start of the ``insertion`` formulation.
It only asks that the desired shapes be (stable) equilibria; whether the rig's 1 mm rows
get from one to the next on that branch is what ``insertion`` adds.

With gravity (the problem's ``[environment]``) the residual and the pivots include the
load's term (:mod:`mcr_opt.model`, at link level: each link's weight at its midpoint), and
the lifted recursion carries rank-5 generators (c 5 and P 15 unknowns per joint).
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
from .formulation_base import DesignResult, Formulation
from .magnetization import profile_for
from .solver_options import ipopt_options

PIVOT_FLOOR = 0.01  # pivots >= this (units of k_bar): keeps the multipliers c = r / d bounded
START_PIVOT = 0.05  # a start's fields are halved until every pivot is >= this (units of k_bar)


@lru_cache(maxsize=None)
def _source_digest() -> str:
    """The code the residual NLP is built from (a key part of its disk cache)."""
    return nlp_cache.source_digest(*(sys.modules[name] for name in (
        __name__, model_symbolic.__name__, affine.__module__, Steps.__module__, profile_for.__module__,
        ipopt_options.__module__)))


class ResidualNLP:
    """The link-level NLP, built once per problem (and margin), solved from many starts."""

    def __init__(self, problem, stability_margin: float | None = None, max_iter: int | None = None):
        robot = problem.robot
        self.problem = problem
        self.profile = profile_for(problem)
        self.fields = FixedField(problem) if problem.fixed_field_T is not None else Steps(problem)
        self.steps = problem.design_step_list
        self.margin = stability_margin
        n, S = robot.n_links, problem.segments_per_link
        self.k_bar = robot.mean_bending_stiffness
        R0 = problem.base_rotation
        options = ipopt_options(problem, **({"max_iter": max_iter} if max_iter else {}))

        # the pivot recursion in units where it is O(1): H / k_bar, the field in units of
        # the coil limit s (a's and b's fourth components then carry |m| s / k_bar and B / s)
        self._s = problem.max_field_T
        self._k_tilde = robot.joint_stiffness_table.reshape(-1) / self.k_bar
        self.n_design = self.profile.n_vars + self.fields.n_vars
        # gravity: the load in the base frame, scaled like the field (w / |w|, n |w| / k_bar)
        w_base = R0.T @ problem.environment.weight_N_per_m(robot.diameter_m)
        self.gravity = bool(np.any(w_base))
        self._rank = 5 if self.gravity else 4
        self._w_scale = float(np.linalg.norm(w_base)) if self.gravity else 1.0
        self._w_base = w_base
        # after p and b: per design step t, the lifted recursion's d (3t), c (12t), P (10 (3t - 1))
        # (rank 5 with gravity: c (15t), P (15 (3t - 1)))
        self._lifted = []
        offset = self.n_design
        if stability_margin is not None:
            for t in self.steps:
                size = sum(model_symbolic.lifted_sizes(t, self._rank))
                self._lifted.append((t, offset))
                offset += size
        self.n_x = offset

        def build() -> dict:
            p = ca.SX.sym("p", self.profile.n_vars)
            b = ca.SX.sym("b", self.fields.n_vars)
            m_all = robot.link_moment_Am2 * self.profile.directions(p)
            k_all = robot.joint_stiffness_table.reshape(-1)
            q_path = problem.path_joint_angles_rad
            J = 0
            cons = list(self.profile.unit_residuals(p))
            lifted = []
            for t in self.steps:
                fns = model_symbolic.chain_functions(t, self.gravity)
                B_base = affine(R0.T, self.fields.fields_at_rows(b, [t * S]))
                args = (q_path[:t].reshape(-1), m_all[3 * (n - t):], k_all[3 * (n - t):], B_base)
                grav = self._gravity_terms(t)
                J += ca.sumsqr(fns["residual"](*args, *grav) / self.k_bar)
                if stability_margin is not None:
                    n_d, n_c, n_P = model_symbolic.lifted_sizes(t, self._rank)
                    d, c, P = ca.SX.sym(f"d{t}", n_d), ca.SX.sym(f"c{t}", n_c), ca.SX.sym(f"P{t}", n_P)
                    scaled = () if not grav else (grav[0] * (self._w_scale / self.k_bar), grav[1] / self._w_scale)
                    cons.append(model_symbolic.lifted_pivot_function(t, self.gravity)(
                        args[0], args[1] * (self._s / self.k_bar), self._k_tilde[3 * (n - t):], B_base / self._s,
                        stability_margin, d, c, P, *scaled))
                    lifted += [d, c, P]
            x = ca.vertcat(p, b, *lifted)
            assert x.numel() == self.n_x
            g = ca.vertcat(*cons) if cons else ca.SX(0, 1)
            return {"x": x, "f": J, "g": g}

        # built once per problem shape on this machine (compiled where that pays), then
        # loaded (mcr_opt/design/nlp_cache.py)
        key_gravity = {"weight_base_N_per_m": w_base} if self.gravity else {}
        self.solver = nlp_cache.cached_solver(
            {**key_gravity, "kind": "residual_nlp", "source": _source_digest(), "robot": robot, "profile": problem.profile,
             "profile_class": type(self.profile).__name__, "fixed_directions": problem.fixed_directions,
             "max_field_T": problem.max_field_T, "fixed_field_T": problem.fixed_field_T,
             "fields_class": type(self.fields).__name__,
             "path_joint_angles_rad": problem.path_joint_angles_rad, "design_steps": problem.design_steps,
             "increment_m": problem.increment_m, "base_rotation": problem.base_rotation,
             "stability_margin": stability_margin, "options": options}, "residual", build, options)
        self.lbx = np.full(self.n_x, -np.inf)
        self.ubx = np.full(self.n_x, np.inf)
        self.lbx[:self.n_design], self.ubx[:self.n_design] = -1.0, 1.0
        for t, offset in self._lifted:  # the pivots d > 0: lambda_min > margin k_bar
            self.lbx[offset:offset + 3 * t] = PIVOT_FLOOR

    def _gravity_terms(self, t: int) -> tuple:
        """() without gravity, else (n (3t), w (3)) of the t distal links (base frame)."""
        if not self.gravity:
            return ()
        n_body = model.gravity_moments(np.full(t, self.problem.robot.link_length_m)).reshape(-1)
        return n_body, self._w_base

    @property
    def sample_dim(self) -> int:
        return self.profile.sample_dim + self.fields.sample_dim

    def start(self, unit_sample: np.ndarray) -> np.ndarray:
        """x0 from uniform samples in [0, 1)^sample_dim (with the lifted pivots filled in)."""
        nu = self.profile.sample_dim
        x0 = np.zeros(self.n_x)
        x0[:self.profile.n_vars] = self.profile.random_start(unit_sample[:nu])
        x0[self.profile.n_vars:self.n_design] = self.fields.random_start(unit_sample[nu:nu + self.fields.n_vars])
        if self.margin is not None:
            x0 = self._stable_start(x0)
        return x0

    def _recursions(self, x) -> list:
        """Per design step, (D, C, P) of the scaled pivot recursion at design x."""
        pr, robot = self.problem, self.problem.robot
        n, S, n_p = robot.n_links, pr.segments_per_link, self.profile.n_vars
        u = self.profile.directions_array(x[:n_p])
        m_tilde = robot.link_moment_Am2 * u * (self._s / self.k_bar)
        k_tilde = self._k_tilde.reshape(-1, 3)
        fields = self.fields.row_fields(x[n_p:self.n_design])
        out = []
        for t in self.steps:
            B_tilde = pr.base_rotation.T @ fields[t * S - 1] / self._s
            grav = self._gravity_terms(t)
            scaled = (grav[0] * (self._w_scale / self.k_bar), grav[1] / self._w_scale) if grav else None
            a, b, k = model.hessian_generators(pr.path_joint_angles_rad[:t], k_tilde[n - t:], m_tilde[n - t:], B_tilde,
                                               gravity=scaled)
            out.append(model.ldl_recursion(a, b, k, self.margin))
        return out

    def _stable_start(self, x0: np.ndarray) -> np.ndarray:
        """The start with its fields halved until every design step is stable with the
        margin (zero field always is), and the lifted recursion's unknowns set to their
        values there: every constraint then holds at the start."""
        x = x0.copy()
        n_p = self.profile.n_vars
        if n_p:  # the unit constraints hold at the start too (from_directions normalises)
            x[:n_p] = self.profile.from_directions(self.profile.directions_array(x[:n_p]))
        for _ in range(30):
            recursions = self._recursions(x)
            if min(D.min() for D, _, _ in recursions) >= START_PIVOT:
                break
            x[n_p:self.n_design] *= 0.5
        indices = model_symbolic.packed_indices(self._rank)
        for (t, offset), (D, C, P) in zip(self._lifted, recursions):
            size = sum(model_symbolic.lifted_sizes(t, self._rank))
            packed = np.array([[Pe[i, j] for i, j in indices] for Pe in P[1:]]).reshape(-1)
            x[offset:offset + size] = np.concatenate([np.maximum(D, PIVOT_FLOOR), C.reshape(-1), packed])
        return x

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
    field_parametrizations = ("steps",)  # Eq. 2 holds at the design steps only: a field per row is not its variable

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
    w_base = problem.base_rotation.T @ problem.environment.weight_N_per_m(robot.diameter_m)
    out = []
    for t, B in zip(problem.design_step_list, step_fields_T):
        q = problem.path_joint_angles_rad[:t]
        B_base = problem.base_rotation.T @ np.asarray(B)
        grav = (model.gravity_moments(np.full(t, robot.link_length_m)), w_base) if np.any(w_base) else None
        _, grad, H = model.energy_derivatives(q, k_all[n - t:], m_all[n - t:], B_base, gravity=grav)
        lam = -grad.reshape(-1, 3)
        out.append({"inserted_links": t, "field_T": np.asarray(B),
                    "joint_angles_desired_rad": q,
                    "residual_Nm": np.linalg.norm(lam, axis=1),
                    "min_hessian_eig": float(np.linalg.eigvalsh(H)[0]) / robot.mean_bending_stiffness})
    return out
