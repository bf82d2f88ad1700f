"""``least_squares``: the insertion model of ``insertion``, solved by a bounded trust-region
Gauss-Newton method (scipy ``least_squares``, ``trf``) instead of IPOPT.

Same variables, same model (:class:`.insertion_model.InsertionModel`), same start (the
paper's residual with a link-level stability margin). What differs is how the limits are
kept: the row stability margin (softness <= 1) and the per-joint branch-continuity limit are
hinge residuals (weight ``HINGE_WEIGHT``: a softness one over its bound costs like
``HINGE_WEIGHT`` mm), not
constraints; the field change per row is only penalised (with a field per row), not
bounded; the coil limit is a bound. It is kept as the side-by-side reference for the
default IPOPT formulation (docs/results.md). Robust designs minimise the mean over
the conditions (least squares cannot state a worst case).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from .formulation_base import DesignResult
from .insertion import FIELD_STEP_MT_PER_MM, JUMP_LIMIT_RAD, row_margin
from .insertion_model import InsertionModel
from .two_stage import TwoStageFormulation

HINGE_WEIGHT = 10.0


class LeastSquaresFormulation(TwoStageFormulation):
    name, solver, default_starts, default_budget = "least_squares", "scipy-least_squares", 8, 60

    def __init__(self, problem, conditions=None):
        super().__init__(problem, conditions)
        self.model = InsertionModel(problem, self.profile, self.fields, self.conditions, margin=row_margin(problem))
        rows_free = self.fields.free_per_row
        self.smooth = (1.0 / (FIELD_STEP_MT_PER_MM * 1e-3)) * self.fields.change_matrix()[3:] if rows_free else None

    def _residuals(self, theta, jacobian: bool):
        m = self.model
        K = len(self.conditions)
        parts, jacs = [], []
        for s in range(K):
            ev = m.evaluate(theta, s, jacobian)
            w = 1.0 / np.sqrt(K)  # the mean of E over the conditions
            hinge_stability = np.maximum(ev.softness - 1.0, 0.0)
            hinge_jump = np.maximum(ev.jump - JUMP_LIMIT_RAD ** 2, 0.0) / JUMP_LIMIT_RAD ** 2
            parts += [w * ev.residuals, HINGE_WEIGHT * hinge_stability, HINGE_WEIGHT * hinge_jump]
            if jacobian:
                jacs += [w * ev.J_residuals, HINGE_WEIGHT * (hinge_stability > 0)[:, None] * ev.J_softness,
                         HINGE_WEIGHT * (hinge_jump > 0)[:, None] * ev.J_jump / JUMP_LIMIT_RAD ** 2]
        p, b = m.split(theta)
        gauge = np.array(self.profile.unit_residuals(p), dtype=float)  # |p_i| = 1 (a gauge)
        parts.append(gauge)
        if jacobian:
            G = np.zeros((len(gauge), m.n_theta))
            bl = self.profile.block
            for i in range(len(gauge)):
                G[i, bl * i:bl * i + bl] = 2 * p[bl * i:bl * i + bl]
            jacs.append(G)
        if self.smooth is not None:
            parts.append(self.smooth @ b)
            if jacobian:
                jacs.append(np.hstack([np.zeros((self.smooth.shape[0], m.n_p)), self.smooth]))
        return (np.concatenate(parts), np.vstack(jacs)) if jacobian else np.concatenate(parts)

    def solve(self, start) -> DesignResult:
        theta0 = self.stage1_theta(start)
        m = self.model
        lo = np.full(m.n_theta, -1.0)
        hi = np.full(m.n_theta, 1.0)
        theta0 = np.clip(theta0, lo + 1e-9, hi - 1e-9)
        if m.n_theta == 0:
            return DesignResult(m.directions(theta0), m.schedule(theta0), True, "nothing to design", 0.0, 0)
        sol = least_squares(lambda t: self._residuals(t, False), theta0,
                            jac=lambda t: self._residuals(t, True)[1], bounds=(lo, hi), method="trf",
                            x_scale="jac", max_nfev=self.problem.max_evaluations, ftol=1e-6, xtol=1e-8,
                            gtol=1e-8)
        # status 0 is the evaluation limit; 1-4 are its convergence tests
        return DesignResult(m.directions(sol.x), m.schedule(sol.x), bool(sol.status > 0), str(sol.message),
                            float(sol.cost), int(sol.nfev))
