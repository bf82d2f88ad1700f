"""The default formulation, ``insertion``: the whole insertion as one NLP solved by IPOPT.

    variables    theta = (p, b): magnetization (:mod:`.magnetization`) and fields
                 (:mod:`.fields`: one per design step, or one per row);
    model        every schedule row's quasi-static equilibrium, reached by continuation
                 from the previous row on the replay's own chain, under every rig
                 condition designed against (:class:`.insertion_model.InsertionModel`);
    objective    the path error over the whole insertion, E = 1/2 |r|^2 [mm^2] (robust:
                 the worst, mean or CVaR of E over the conditions,
                 :class:`mcr_opt.rig_conditions.RobustObjective`), plus, with a field per
                 row, a smoothness term (1.5 mT of change costs as much as 1 mm);
    constraints  at every row and under every condition every eigenvalue of the
                 energy Hessian >= ``margin``, as a smooth spectral penalty <= 1
                 (stable, away from the folds where the robot snaps;
                 :mod:`.stability`) and a soft maximum over the
                 joints of the angle change from the previous row <= ``jump_limit``
                 (branch continuity per joint: a snap is a jump); with a ``[lumen]`` designed for, the room every row's segment
                 ends have left in it (a soft minimum, :mod:`.insertion_model`) >= 0,
                 which keeps the lumen's margin (elastic: a slack per row at an exact
                 L1 penalty, ``CLEARANCE_WEIGHT``); the coil limit per axis (bounds); the
                 field change per row <= ``[field] max_change_mT_per_row`` (linear).

The model enters the NLP as one CasADi Function with an exact Jacobian (implicit-function
sensitivities of each row's equilibrium). Its own second derivative is declared zero, so
the Hessian of the Lagrangian that CasADi hands IPOPT is the Gauss-Newton one,
sum J^T J over the least-squares terms: positive semidefinite, cheap, and exact to first
order where the residuals are small, which is where a good design is. A trial point
whose replay leaves its branch (a joint jumps by more than ``SNAP_LIMIT_RAD`` in a row,
or a row is unstable) under a condition that stayed on it at the solve's start is an
evaluation error: the model returns NaN and IPOPT cuts the step back, instead of
extrapolating across a discontinuity of the model. Why not every
row's joint angles as NLP unknowns with the equilibrium as equality constraints: the
solver is then free to move the rows onto other roots of the same equations (unstable
ones, or other branches), which the robot cannot follow; see docs/design.md.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..rig_conditions import NOMINAL, WorstCase
from .formulation_base import DesignResult
from .gauge import RotationGauge
from .insertion_model import InsertionModel
from .two_stage import TwoStageFormulation
from .solver_options import ipopt_options

# Row stability margin as a fraction of the segmented chain's zero-field smallest
# eigenvalue (S k_min for S segments per link): the robot must keep this fraction of the
# stiffness it has without a field, in every row. (Stated in units of k_bar it would be
# 1 % of that eigenvalue, a margin that never binds.)
MARGIN_FRACTION = 0.1
# Branch continuity per joint and row, over the joints already out (the segment that has
# just emerged bends from straight). The shipped designs' replays move no such joint by
# more than 0.9 deg in a row (docs/design.md): the bound leaves them 4x that, and a change
# past the snap limit is another branch, never a step IPOPT may take.
JUMP_LIMIT_RAD = np.radians(4.0)
SNAP_LIMIT_RAD = np.radians(8.0)
FIELD_STEP_MT_PER_MM = 1.5  # rows parametrization: field change that costs like 1 mm
TIKHONOV = 1e-3
# The planar rotation gauge's tie-break [mm^2 per unit^2]. Along the gauge the path cost is
# flat to ~2e-3 (measured on the bile duct's Gauss-Newton spectrum), so without it IPOPT
# takes long Gauss-Newton steps along a curved orbit that it then has to undo (the steps
# zigzag, the dual infeasibility stalls); at 0.1 the gauge is about as stiff as the
# design's other directions.
GAUGE_WEIGHT = 0.1
ROBUST_PASSES = 3  # active-scenario passes of a robust design
CLEARANCE_PENALTY = 10.0  # mm of error per mm out of the lumen's allowed room (choosing the active scenarios)
# The lumen constraints' exact L1 penalty [mm^2 per mm a row is out of its room]: above
# the constraints' multipliers wherever the lumen can be kept (then the slacks end at
# zero), so the design is as it would be with hard constraints, from any start.
CLEARANCE_WEIGHT = 30.0
SLACK_START_MM = 0.01
# Iterations of the lumen pass (nominal, from a design made without the lumen): measured on
# the bile duct's stenosis, the room the rows lack shrinks from 0.8 to 0.2 mm in 80 and no
# further in 200; at 15 (a robust pass's) it barely moves.
LUMEN_MAX_ITER = 60
ACTIVE_FIRST = 3  # worst conditions added to nominal in the first pass
ACTIVE_MORE = 2  # added in later passes (those worse than the NLP's worst)
# IPOPT iterations per robust pass (from a good nominal design): at 15 the pancreatic
# duct's passes stopped at 0.63 mm worst rig error, at 30 they reach 0.57 (bile unchanged,
# 0.50), docs/design.md "Robust design"
ROBUST_MAX_ITER = 30
# IPOPT's iteration cap per start: a guard, not the budget. Measured on the ducts' 8 seeded
# starts (docs/design.md, "Convergence"): after a probe, the starts that converge do so
# within it; run straight from stage 1, the bile duct's take 26-46 (a guard of 60 with a
# 20-iteration probe converged more of them but made the pancreatic robust design worse).
INSERTION_MAX_ITER = 40
# A start is first probed for this many iterations; the multistart then drops the starts
# whose objective is more than DROP_RATIO times the best probe's (docs/design.md,
# "Convergence"), and the others go on to IPOPT's tolerances.
PROBE_ITER = 10
DROP_RATIO = 3.0
# From a start near a design (stage 1's) a small, monotone barrier: the adaptive strategy
# raised it to ~2 on starts whose replay snaps, and the path cost (a few mm^2) then
# drowned in the barrier terms (measured: 2 more of 8 bile-duct starts converge).
INSERTION_IPOPT = {"tol": 1e-6, "acceptable_tol": 1e-2, "acceptable_iter": 3,
                   "acceptable_obj_change_tol": 1e-3,
                   "mu_strategy": "monotone", "mu_init": 1e-3, "bound_push": 1e-6, "bound_frac": 1e-6}


def row_margin(problem) -> float:
    """The rows' eigenvalue margin in the replay's units (smallest Hessian eigenvalue / k_bar):
    :data:`MARGIN_FRACTION` of the segmented chain's zero-field smallest eigenvalue."""
    robot = problem.robot
    zero_field = problem.segments_per_link * float(np.min(robot.joint_stiffness_table)) / robot.mean_bending_stiffness
    return MARGIN_FRACTION * zero_field


def design_terms(problem, fields, profile, p, b, sym):
    """What the insertion NLPs add to the path cost, for symbolic p and b (``sym`` makes
    their symbols: ``ca.MX.sym`` or ``ca.SX.sym``): (f, constraints, gauge, gauge_start).

    f: with a field per row, the smoothness term; the Tikhonov tie-break on b; the
    penalty on |p_i| and the rotation gauge's tie-break (below). constraints: the field
    change per row (linear, each limit once), as (expression, lower, upper). gauge: the
    index into p of the gauge component (None without a gauge); gauge_start: the NLP
    parameter its tie-break holds it near (0 x 1 without a gauge).
    """
    f = 0
    if fields.n_vars and fields.free_per_row:
        w = 1.0 / (FIELD_STEP_MT_PER_MM * 1e-3)
        f += 0.5 * ca.sumsqr(w * ca.mtimes(ca.DM(fields.change_matrix()[3:]), b))
    # a tie-break toward weaker fields; 1e-3 of (b in coil-limit units)^2 is far below 1 mm^2
    f += 0.5 * TIKHONOV * ca.sumsqr(b)
    # |p_i| is a gauge (the model normalises each link's direction). Fixed by a penalty,
    # not by unit equalities: their multipliers would add an indefinite curvature
    # (-2 lambda I) on p during the iterations, and cancel any tie-break on p.
    unit = profile.unit_residuals(p)
    if unit:
        f += 0.5 * ca.sumsqr(ca.vertcat(*unit))
    # a planar path's rotation gauge (all directions and fields turned together about
    # the bending axis leave every planar equilibrium unchanged): a tie-break that is
    # not invariant to it makes the minimiser isolated
    # The tie-break holds that component near its value at the start (a parameter):
    # pulling every start to one representative would turn whole designs through
    # the replay's branches on the way.
    gauge = RotationGauge.of(problem, profile, fields)
    gauge = None if gauge is None else gauge.component
    gauge_start = sym("gauge_start", 0 if gauge is None else 1)
    if gauge is not None:
        f += 0.5 * GAUGE_WEIGHT * (p[gauge] - gauge_start) ** 2
    cons = []
    if fields.n_vars:
        dB = problem.max_field_change_T
        C, c0 = fields.distinct_changes()  # each limit once (LICQ)
        cons.append((ca.mtimes(ca.DM(C), b) + ca.DM(c0), -dB, dB))
    return f, cons, gauge, gauge_start


class _ModelFunction(ca.Callback):
    """theta -> stacked model outputs, with the model's exact Jacobian."""

    def __init__(self, name, nlp):
        ca.Callback.__init__(self)
        self.nlp = nlp
        self.construct(name, {})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.nlp.model.n_theta, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.nlp.n_out, 1)

    def eval(self, arg):
        return [self.nlp.values(np.array(arg[0]).reshape(-1))]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jacobian = _JacobianFunction(name, self.nlp, inames, onames)
        return self._jacobian


class _JacobianFunction(ca.Callback):
    """(theta, outputs) -> d outputs / d theta; its own derivative is zero (Gauss-Newton)."""

    def __init__(self, name, nlp, inames, onames):
        ca.Callback.__init__(self)
        self.nlp = nlp
        self.construct(name, {})

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.nlp.model.n_theta if i == 0 else self.nlp.n_out, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.nlp.n_out, self.nlp.model.n_theta)

    def eval(self, arg):
        return [self.nlp.jacobian(np.array(arg[0]).reshape(-1))]

    def has_jacobian(self):
        return True

    def has_jac_sparsity(self, oind, iind):
        return True

    def get_jac_sparsity(self, oind, iind, symmetric):
        # structurally zero: without this, CasADi assumes dense (outputs*theta) x outputs
        # patterns, O(outputs^2 theta): gigabytes for a robust NLP
        n_in = self.nlp.model.n_theta if iind == 0 else self.nlp.n_out
        return ca.Sparsity(self.nlp.n_out * self.nlp.model.n_theta, n_in)

    def get_jacobian(self, name, inames, onames, opts):
        n_out, n_theta = self.nlp.n_out, self.nlp.model.n_theta
        x = ca.MX.sym("x", n_theta)
        y = ca.MX.sym("y", n_out)
        j = ca.MX.sym("j", n_out, n_theta)
        zeros = [ca.MX(n_out * n_theta, n_theta), ca.MX(n_out * n_theta, n_out)]
        self._zero = ca.Function(name, [x, y, j], zeros, inames, onames)
        return self._zero


class InsertionNLP:
    """Built once per problem shape and set of conditions; solved from many starts."""

    def __init__(self, problem, fields, profile, conditions=(NOMINAL,), objective=None, *,
                 margin: float | None = None, jump_limit_rad: float = JUMP_LIMIT_RAD,
                 max_iter: int | None = None, lumen: bool = True):
        margin = row_margin(problem) if margin is None else margin
        self.problem, self.fields, self.profile = problem, fields, profile
        self.conditions = tuple(conditions)
        self.model = InsertionModel(problem, profile, fields, self.conditions, margin=margin, lumen=lumen)
        m = self.model
        K = len(self.conditions)
        self.block = m.n_res + m.rows + m.n_jump + m.n_clear  # outputs per condition
        self._on_branch = np.ones(len(self.conditions), dtype=bool)  # conditions held to their branch
        self.n_out = K * self.block
        self._fn = _ModelFunction("insertion_model", self)

        theta = ca.MX.sym("theta", m.n_theta)
        y = self._fn(theta)
        p, b = theta[:m.n_p], theta[m.n_p:]
        # the per-condition path costs 1/2 |r_s|^2 as one SX Function of the outputs: its
        # Hessian in y is sparse (diagonal), which keeps CasADi's Gauss-Newton assembly
        # J^T H_yy J from forming dense (outputs x outputs) intermediates in MX
        y_sx = ca.SX.sym("y", self.n_out)
        cost_fn = ca.Function("path_costs", [y_sx], [ca.vertcat(*[
            0.5 * ca.sumsqr(y_sx[s * self.block:s * self.block + m.n_res]) for s in range(K)])])
        cost_y = cost_fn(y)
        costs = [cost_y[s] for s in range(K)]
        cons = []
        for s in range(K):
            o = s * self.block
            softness = y[o + m.n_res:o + m.n_res + m.rows]
            jump = y[o + m.n_res + m.rows:o + m.n_res + m.rows + m.n_jump]
            cons += [(softness, -np.inf, 1.0), (jump, -np.inf, jump_limit_rad ** 2)]
        # the lumen: every row's soft-min room + its slack >= 0 (insertion_model), the slacks
        # (how far a row is out, mm) at an exact L1 penalty in the objective: an elastic
        # constraint, so that a start far out of the lumen is not a restoration problem
        slacks = [ca.MX.sym(f"lumen_slack_{s}", m.n_clear) for s in range(K)] if m.n_clear else []
        for s, slack in enumerate(slacks):
            o = s * self.block
            cons.append((y[o + self.block - m.n_clear:o + self.block] + slack, 0.0, np.inf))
        extra_vars = []
        if K == 1:
            f = costs[0]
        else:
            objective = objective or WorstCase()
            f, obj_cons, extra_vars = objective.epigraph(costs, lambda name, n: ca.MX.sym(name, n))
            cons += obj_cons
        terms, field_cons, self.gauge, gauge_start = design_terms(problem, fields, profile, p, b, ca.MX.sym)
        f += terms
        for slack in slacks:  # the lumen's elastic clearance rows, at an exact L1 penalty
            f += CLEARANCE_WEIGHT * ca.sum1(slack)
        cons += field_cons
        x = ca.vertcat(theta, *[v for v, *_ in extra_vars], *slacks)
        g = ca.vertcat(*[c for c, _, _ in cons])
        self.lbg = np.concatenate([np.broadcast_to(lo, (c.numel(),)) for c, lo, _ in cons])
        self.ubg = np.concatenate([np.broadcast_to(hi, (c.numel(),)) for c, _, hi in cons])
        self.lbx = np.concatenate([np.full(m.n_theta, -1.0)] + [np.full(v.numel(), lo) for v, lo, _, _ in extra_vars]
                                  + [np.zeros(v.numel()) for v in slacks])
        self.ubx = np.concatenate([np.full(m.n_theta, 1.0)] + [np.full(v.numel(), hi) for v, _, hi, _ in extra_vars]
                                  + [np.full(v.numel(), np.inf) for v in slacks])
        self._extra_start = [(v.numel(), x0) for v, _, _, x0 in extra_vars]
        ours = {**INSERTION_IPOPT, "max_iter": max_iter or problem.max_evaluations or INSERTION_MAX_ITER}
        self.solver = ca.nlpsol("insertion", "ipopt", {"x": x, "f": f, "g": g, "p": gauge_start},
                                ipopt_options(problem, **ours))

    # the model, stacked over conditions, for the CasADi Function
    def values(self, theta) -> np.ndarray:
        out = []
        for s in range(len(self.conditions)):
            ev = self.model.evaluate(theta, s)
            if self._on_branch[s] and not on_branch(ev):
                return np.full(self.n_out, np.nan)  # an evaluation error: IPOPT cuts the step
            out += [ev.residuals, ev.softness, ev.jump] + ([ev.clear] if self.model.n_clear else [])
        return np.concatenate(out)

    def jacobian(self, theta) -> np.ndarray:
        out = []
        for s in range(len(self.conditions)):
            ev = self.model.evaluate(theta, s, jacobian=True)
            out += [ev.J_residuals, ev.J_softness, ev.J_jump] + ([ev.J_clear] if self.model.n_clear else [])
        return np.vstack(out)

    def solve(self, theta0: np.ndarray):
        """(theta, objective, success, iterations, status) from one start."""
        theta0 = np.clip(np.asarray(theta0, dtype=float), -1.0, 1.0)
        # the conditions whose replay is on one branch at the start are held to it
        self._on_branch = np.array([on_branch(self.model.evaluate(theta0, s)) for s in range(len(self.conditions))])
        x0 = [theta0]
        for n, start in self._extra_start:
            x0.append(np.full(n, start))
        if len(self.conditions) > 1 and self._extra_start:  # epigraph variables: start feasible
            costs = [0.5 * float(np.sum(self.model.evaluate(theta0, s).residuals ** 2))
                     for s in range(len(self.conditions))]
            x0[1:] = [np.full(n, max(costs) if n == 1 else 0.0) for n, _ in self._extra_start]
        if self.model.n_clear:  # the lumen's slacks: start where every row is in
            x0 += [np.maximum(0.0, -self.model.evaluate(theta0, s).clear) + SLACK_START_MM
                   for s in range(len(self.conditions))]
        sol = self.solver(x0=np.concatenate(x0), lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg,
                          p=theta0[[self.gauge]] if self.gauge is not None else [])
        stats = self.solver.stats()
        x = np.array(sol["x"]).reshape(-1)
        return (x[:self.model.n_theta], float(sol["f"]), bool(stats["success"]),
                int(stats.get("iter_count", -1)), str(stats["return_status"]))


def on_branch(ev) -> bool:
    """Whether a replay stays on one branch: every row stable, no joint moving more than
    ``SNAP_LIMIT_RAD`` from one row to the next."""
    return ev.replay.stable_throughout and ev.max_jump_rad <= SNAP_LIMIT_RAD


class InsertionFormulation(TwoStageFormulation):
    """Stage 1: the paper's residual with a link-level stability margin (IPOPT);
    stage 2: the whole insertion (IPOPT), from stage 1's design; with ``[robust]``,
    stage 3: the same NLP over the active rig conditions (below), from stage 2's design.

    Robust designs are solved by active scenarios (a cutting-plane method for the
    min-max): the NLP holds nominal plus the conditions whose replay is worst at the
    current design; after each solve every declared condition is replayed, and any
    that is now worse than the NLP's worst joins the NLP, until none does (at most
    ``ROBUST_PASSES`` passes). At the end the declared conditions left out of the NLP are
    certified by replay to be no worse than those in it, so the design solves the
    problem over *all* conditions at a fraction of the cost of carrying them all.
    """

    name, solver, default_starts, default_budget = "insertion", "ipopt", 8, INSERTION_MAX_ITER
    drop_ratio = DROP_RATIO

    def __init__(self, problem, conditions=None):
        super().__init__(problem, conditions)
        self.objective = problem.robust.robust_objective if problem.robust is not None else None
        # stage 2 leaves the lumen out: from stage 1's design (often far off the path in
        # the replay) the path alone converges far faster; the lumen enters from its design
        self._probe_nlp = None
        self._rest_nlps: dict = {}  # stage 2 after a probe, by its remaining iteration budget
        self.checker = InsertionModel(problem, self.profile, self.fields, self.conditions, margin=row_margin(problem))
        self._robust_nlps: dict = {}
        self._lumen_nlp = None

    def condition_errors(self, theta) -> np.ndarray:
        """Mean path error [mm] of the design under every declared condition (replay),
        +inf where the replay is unstable somewhere (an unstable condition is worst). With
        a lumen designed for, a condition where the robot leaves its allowed room counts
        ``CLEARANCE_PENALTY`` mm worse per mm it is out, so that it joins the NLP."""
        return np.array([self._condition_value(theta, s) for s in range(len(self.conditions))])

    def _condition_value(self, theta, s: int) -> float:
        ev = self.checker.evaluate(theta, s)
        err = ev.replay.mean_spatial_error_mm if ev.replay.stable_throughout else np.inf
        return err + (CLEARANCE_PENALTY * max(0.0, -float(np.min(ev.clear))) if ev.clear is not None else 0.0)

    def _out_of_lumen(self, theta, conditions) -> bool:
        """Whether the design leaves its room in the lumen under any of these conditions."""
        return self.lumen_designed and any(float(np.min(self.checker.evaluate(theta, s).clear)) < 0.0
                                           for s in conditions)

    def _robust_nlp(self, active: tuple, lumen: bool = False) -> InsertionNLP:
        if (active, lumen) not in self._robust_nlps:
            self._robust_nlps[active, lumen] = InsertionNLP(
                self.problem, self.fields, self.profile, [self.conditions[i] for i in active], self.objective,
                max_iter=min(ROBUST_MAX_ITER, self.problem.max_evaluations or ROBUST_MAX_ITER), lumen=lumen)
        return self._robust_nlps[active, lumen]

    def _result(self, theta, f, ok, iters, status, info=None) -> DesignResult:
        m = self.checker
        return DesignResult(m.directions(theta), m.schedule(theta), ok, status, f, iters, info or {}, theta)

    @property
    def lumen_designed(self) -> bool:
        return self.checker.n_clear > 0

    def solve(self, start) -> DesignResult:
        """Stages 1 and 2: the nominal design; with a lumen designed for and no robust
        stage to take it in, the lumen pass from stage 2's design."""
        return self.resume(self.probe(start))

    def probe(self, start) -> DesignResult:
        """Stage 1, then the first ``PROBE_ITER`` IPOPT iterations of stage 2."""
        if self._probe_nlp is None:
            self._probe_nlp = InsertionNLP(self.problem, self.fields, self.profile, self.conditions[:1], lumen=False,
                                           max_iter=min(PROBE_ITER, self.problem.max_evaluations or PROBE_ITER))
        return self._result(*self._probe_nlp.solve(self.stage1_theta(start)))

    def resume(self, result: DesignResult) -> DesignResult:
        """Stage 2 on to IPOPT's tolerances (the rest of the iteration guard) from a probe,
        then the lumen pass where a lumen is designed for and no robust stage takes it in."""
        budget = (self.problem.max_evaluations or INSERTION_MAX_ITER) - result.iterations
        if not result.converged and budget > 0:
            nlp = self._rest_nlp(budget)
            theta, f, ok, iters, status = nlp.solve(result.variables)
            result = self._result(theta, f, ok, result.iterations + iters, status)
        if self.lumen_designed and len(self.conditions) == 1:
            result = self._lumen_pass(result)
        return result

    def _rest_nlp(self, max_iter: int) -> "InsertionNLP":
        if max_iter not in self._rest_nlps:
            self._rest_nlps[max_iter] = InsertionNLP(self.problem, self.fields, self.profile, self.conditions[:1],
                                                     lumen=False, max_iter=max_iter)
        return self._rest_nlps[max_iter]

    def _lumen_pass(self, result: DesignResult) -> DesignResult:
        """The nominal NLP with the lumen in, ``LUMEN_MAX_ITER`` iterations from a design
        made without it, where that design leaves its room on the nominal rig; kept only if
        it is better there (the clearance counted as in :meth:`condition_errors`). The
        robust passes, if any, take the other conditions from there."""
        if not self._out_of_lumen(result.variables, (0,)):
            return result  # already in: the lumen changes nothing
        if self._lumen_nlp is None:
            self._lumen_nlp = InsertionNLP(self.problem, self.fields, self.profile, self.conditions[:1],
                                           max_iter=LUMEN_MAX_ITER)
        theta = result.variables
        theta_new, f_new, ok_new, it, status_new = self._lumen_nlp.solve(theta)
        before, after = (self._condition_value(t, 0) for t in (theta, theta_new))
        info = {**(result.info or {}), "lumen_pass": {"iterations": it, "kept": bool(after <= before)}}
        if info["lumen_pass"]["kept"]:
            return self._result(theta_new, f_new, ok_new, result.iterations + it, status_new, info)
        return self._result(theta, result.objective, result.converged, result.iterations + it, result.status, info)

    def robustify(self, result: DesignResult) -> DesignResult:
        """Stage 3: the active-scenario passes from a nominal design (with the lumen in the
        NLP when one is designed for and the design leaves its room under some declared
        condition; a pass that leaves it is counted worse either way)."""
        if len(self.conditions) == 1:
            return result
        if self.lumen_designed:
            result = self._lumen_pass(result)
        theta, f, ok, iters = result.variables, result.objective, result.converged, result.iterations
        status = result.status
        active = (0,)
        passes = []
        errors = self.condition_errors(theta)
        for _ in range(ROBUST_PASSES):
            worst_in = max(errors[list(active)])
            outside = [int(i) for i in np.argsort(-errors) if int(i) not in active and errors[i] >= worst_in - 1e-9]
            if not outside and len(active) > 1:
                break  # certified: no declared condition is worse than the NLP's worst
            add = outside[:ACTIVE_FIRST if len(active) == 1 else ACTIVE_MORE] or \
                [int(i) for i in np.argsort(-errors) if int(i) not in active][:ACTIVE_FIRST]
            active = tuple(sorted(set(active) | set(add)))
            nlp = self._robust_nlp(active, self._out_of_lumen(theta, range(len(self.conditions))))
            theta_new, f_new, ok_new, it, status_new = nlp.solve(theta)
            iters += it
            errors_new = self.condition_errors(theta_new)
            passes.append({"active": [self.conditions[i].label for i in active], "iterations": it,
                           "worst_mm": float(np.max(errors_new))})
            if self._value(errors_new) <= self._value(errors):  # never trade a better design away
                theta, f, errors, ok, status = theta_new, f_new, errors_new, ok_new, status_new
        info = {**(result.info or {}), "passes": passes, "condition_errors_mm": [float(e) for e in errors],
                "active": [self.conditions[i].label for i in active]}
        return self._result(theta, f, ok, iters, status, info)

    def _value(self, errors) -> float:
        return self.objective.value(errors) if self.objective is not None else float(np.max(errors))
