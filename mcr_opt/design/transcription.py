"""The formulation ``transcription``: the insertion inside the CasADi graph (docs/design.md).

The same design problem as ``insertion`` (:mod:`.insertion`), transcribed
simultaneously instead of through the replay callback:

    variables    theta = (p, b) as in ``insertion``; per transcribed row r (r segments
                 out), per segment: its joint angles q (3), world frame R (9) and distal
                 moment sum M (3), and the lifted LDL^T pivot recursion of the row's
                 Hessian (d, c, P: 15 per joint); 60 per segment
                 (:func:`mcr_opt.model_symbolic.lifted_segment_residuals`);
    equalities   each row's quasi-static equilibrium, energy gradient = 0 (in units of
                 k_bar), on the replay's segmented chain; the frames' and moments'
                 recursions; the pivot recursion (60 per segment: square in the row's
                 unknowns, so they are functions of theta where the Jacobian is regular);
    bounds       d_r >= ``PIVOT_FLOOR`` for the Hessian minus the row margin
                 (:func:`.insertion.row_margin`, the same as ``insertion``): every row stable
                 with that margin; the coil limit on b;
    inequalities per joint, |q_r - q_prev| <= ``CONTINUITY_RAD_PER_ROW`` times the rows between
                 them (the previous transcribed row's angles, the segments that emerged since
                 at zero): the rig's continuation moves every joint by under 1 deg per
                 1 mm row on the shipped designs, a snap onto another branch by far more;
                 the field change per row (as ``insertion``);
    objective    the path cost of ``insertion`` (design steps weight 1, follow-the-leader
                 points between them), over the transcribed rows, plus its tie-breaks
                 (:func:`.insertion.design_terms`).

Rows: every ``stride``-th row (:data:`STRIDE`, 5: every 2nd row did not converge within
the budget on the bile duct, docs/design.md) and every design-step row. The
start is the replay of stage 1's design, so the initial guess is a continuation
solution. Every residual involves one segment and its neighbours, so the Jacobian and
the exact Hessian of the Lagrangian (CasADi's AD) are banded within a row plus theta's
columns, and MUMPS factors them in O(segments). The solver is built once per
problem shape and kept in the disk cache (:mod:`.nlp_cache`). Whatever the NLP says,
the design is judged by replaying it (the multistart does), and the largest difference
between the transcribed rows and the replay's (``info["branch_deviation_deg"]``) says
whether the NLP stayed on the continuation's branch. Robust designs continue from the
nominal design with ``insertion``'s active-scenario passes (the callback NLP).
"""

from __future__ import annotations

import sys
from functools import lru_cache

import casadi as ca
import numpy as np

from .. import model, model_symbolic
from . import nlp_cache
from .insertion import INSERTION_IPOPT, InsertionFormulation, design_terms, row_margin
from .insertion_model import MM, InsertionModel
from .residual import PIVOT_FLOOR
from .solver_options import ipopt_options

STRIDE = 5  # every 5th row (5 mm on the ducts) and the design-step rows; see docs/design.md
# per-joint change allowed per row: about 1.7x the largest a continuation made on the
# shipped duct designs (0.9 deg per row, 1.8 deg for a segment emerging)
CONTINUITY_RAD_PER_ROW = np.radians(1.5)
DEFAULT_BUDGET = 200  # IPOPT iterations per start (the stopping rules are insertion's)
# unknowns (and equalities) per segment of a row: q 3, frames 9, distal moments 3 and the
# lifted pivot recursion 45 (less 10 per row: no state after the last joint)
ROW_SIZE = SEGMENT_SIZE = 60
SEGMENT_INPUTS = SEGMENT_SIZE + 9 + 3 + 10 + 9  # own chunk, R_prev, M_next, P_in, m, k, B


@lru_cache(maxsize=None)
def _source_digest() -> str:
    from . import fields, gauge, insertion, magnetization, residual
    return nlp_cache.source_digest(*(sys.modules[name] for name in (
        __name__, model_symbolic.__name__, insertion.__name__, fields.__name__, gauge.__name__,
        magnetization.__name__, residual.__name__)))


def _lifted_chain_values(q, m_body):
    """Numeric (R (9n), M (3n)): every segment's world rotation (column-major) and distal
    moment sum at joint angles q (n, 3), the values of
    :func:`mcr_opt.model_symbolic.lifted_segment_residuals`' frame unknowns where its
    kinematic residuals vanish."""
    rots = model.chain_rotations(np.asarray(q, dtype=float).reshape(-1, 3))
    m_world = np.einsum("nij,nj->ni", rots, np.asarray(m_body, dtype=float).reshape(-1, 3))
    distal = np.cumsum(m_world[::-1], axis=0)[::-1]
    return rots.transpose(0, 2, 1).reshape(-1), distal.reshape(-1)


class TranscriptionNLP:
    """The simultaneous NLP, built (or loaded) once per problem shape; solved from many starts.

    x = (theta, then per transcribed row, per segment base first: q 3, R 9, M 3, d 3,
    c 12, P 30 (20 for a row's last segment)); the segment residuals
    (:func:`mcr_opt.model_symbolic.lifted_segment_residuals`) are one SX Function mapped
    over every segment of every row, so the symbolic work of the build does not grow
    with the rows, and the path cost and the continuity constraints are linear maps of x.
    """

    def __init__(self, problem, fields, profile, *, stride: int = STRIDE, margin: float | None = None,
                 max_iter: int | None = None):
        robot = problem.robot
        self.problem, self.fields, self.profile = problem, fields, profile
        self.margin = row_margin(problem) if margin is None else margin
        self.model = InsertionModel(problem, profile, fields, margin=self.margin)
        S, n_rows = problem.segments_per_link, fields.rows
        design_rows = {t * S for t in problem.design_step_list}
        self.rows = sorted(set(range(stride, n_rows + 1, stride)) | design_rows | {n_rows})
        self.n_p, self.n_b = profile.n_vars, fields.n_vars
        self.n_theta = self.n_p + self.n_b
        self.k_bar = robot.mean_bending_stiffness
        self._s = problem.max_field_T
        self.n_total = robot.n_links * S
        self._link_of = np.arange(self.n_total) // S
        # the replay's segmented chain, in units where the pivots are O(1) (as stage 1)
        self._k = (robot.joint_stiffness_table[self._link_of] * S / self.k_bar).reshape(-1)
        self._m_scale = robot.link_moment_Am2 / S * self._s / self.k_bar
        self._seg = robot.link_length_m / S
        # per row, the offset of its block; per segment (row, i), the offset of its chunk
        self.layout, offset = [], self.n_theta
        for r in self.rows:
            self.layout.append((r, offset))
            offset += ROW_SIZE * r - 10
        self.n_x = offset
        ours = {**INSERTION_IPOPT, "max_iter": max_iter or DEFAULT_BUDGET}
        options = ipopt_options(problem, **ours)
        self.solver = nlp_cache.cached_function(
            {"kind": "transcription_nlp", "source": _source_digest(), "robot": robot, "profile": problem.profile,
             "profile_class": type(profile).__name__, "fixed_directions": problem.fixed_directions,
             "max_field_T": problem.max_field_T, "fixed_field_T": problem.fixed_field_T,
             "max_field_change_T": problem.max_field_change_T,
             "fields_class": type(fields).__name__, "path_joint_angles_rad": problem.path_joint_angles_rad,
             "design_steps": problem.design_steps, "increment_m": problem.increment_m,
             "base_rotation": problem.base_rotation, "base_origin_m": problem.base_origin_m,
             "rows": self.rows, "margin": self.margin, "options": options}, lambda: self._build(options))
        _, _, self.gauge, _ = design_terms(problem, fields, profile, ca.SX.sym("p", self.n_p),
                                           ca.SX.sym("b", self.n_b), ca.SX.sym)
        self.lbx, self.ubx = np.full(self.n_x, -np.inf), np.full(self.n_x, np.inf)
        self.lbx[:self.n_theta], self.ubx[:self.n_theta] = -1.0, 1.0
        for _, chunk in self._segments():
            self.lbx[chunk + 15:chunk + 18] = PIVOT_FLOOR
        self.lbg, self.ubg = self._constraint_bounds()

    def _segments(self):
        """(row, chunk offset) of every transcribed segment, rows in order, base first."""
        for r, off in self.layout:
            for i in range(r):
                yield r, off + SEGMENT_SIZE * i

    # ----------------------------------------------------------------- the symbolic NLP
    def _segment_function(self) -> ca.Function:
        z = ca.SX.sym("z", SEGMENT_INPUTS)
        parts, o = [], 0
        for size in (3, 9, 3, 3, 12, 30, 9, 3, 10, 3, 3, 3):
            parts.append(z[o:o + size])
            o += size
        q, R, M, d, c, P_out, R_prev, M_next, P_in, m, k, B = parts
        res = model_symbolic.lifted_segment_residuals(q, R_prev, R, M, M_next, m, k, B, self.margin, d, c, P_in, P_out)
        return ca.Function("segment", [z], [res])

    def _gather(self):
        """(pool index per segment input (SEGMENT_INPUTS x segments), constants, kept outputs)."""
        consts = np.concatenate([[0.0, 1.0], self._k])
        n_m, n_B = 3 * self.problem.robot.n_links, 3 * len(self.rows)
        o_m, o_B, o_c = self.n_x, self.n_x + n_m, self.n_x + n_m + n_B
        zero, one = o_c, o_c + 1
        eye = [one if a == b else zero for b in range(3) for a in range(3)]
        cols, keep, n_out = [], [], 0
        for j, (r, off) in enumerate(self.layout):
            for i in range(r):
                chunk = off + SEGMENT_SIZE * i
                last = i == r - 1
                own = list(range(chunk, chunk + (SEGMENT_SIZE - 10 if last else SEGMENT_SIZE))) + [zero] * (10 if last else 0)
                prev = off + SEGMENT_SIZE * (i - 1)
                R_prev = list(range(prev + 3, prev + 12)) if i else eye
                M_next = list(range(chunk + SEGMENT_SIZE + 12, chunk + SEGMENT_SIZE + 15)) if not last else [zero] * 3
                P_in = list(range(prev + 50, prev + 60)) if i else [zero] * 10
                seg = self.n_total - r + i  # the robot's segment index
                link = self._link_of[seg]
                cols.append(own + R_prev + M_next + P_in + [o_m + 3 * link + a for a in range(3)]
                            + [o_c + 2 + 3 * seg + a for a in range(3)] + [o_B + 3 * j + a for a in range(3)])
                keep += list(range(n_out, n_out + (SEGMENT_SIZE - 10 if last else SEGMENT_SIZE)))
                n_out += SEGMENT_SIZE
        return np.array(cols).T, consts, keep

    def _path_map(self):
        """(A, c): the weighted path residuals [mm] are A x + c (the link ends are linear in
        the frames: p_j = origin + R0 sum_(i < j) R_i e_z l)."""
        pr = self.problem
        weights = self._row_weights()
        rows_i, cols_i, vals, c = [], [], [], []
        n = 0
        for r, off in self.layout:
            for col, world, w in self.model.targets[r - 1]:
                scale = w * weights[r] / MM
                for a in range(3):
                    for i in range(col):
                        for b_ in range(3):
                            rows_i.append(n + a)
                            cols_i.append(off + SEGMENT_SIZE * i + 3 + 6 + b_)
                            vals.append(scale * pr.base_rotation[a, b_] * self._seg)
                    c.append(scale * (pr.base_origin_m[a] - world[a]))
                n += 3
        return ca.DM.triplet(rows_i, cols_i, vals, n, self.n_x), np.array(c)

    def _continuity_map(self):
        """D with D x the change of every joint from the previous transcribed row (the
        segments that emerged since from zero)."""
        rows_i, cols_i, vals = [], [], []
        n, prev = 0, None
        for r, off in self.layout:
            new = r - (prev[0] if prev else 0)
            for i in range(r):
                for a in range(3):
                    rows_i.append(n)
                    cols_i.append(off + SEGMENT_SIZE * i + a)
                    vals.append(1.0)
                    if i >= new:
                        rows_i.append(n)
                        cols_i.append(prev[1] + SEGMENT_SIZE * (i - new) + a)
                        vals.append(-1.0)
                    n += 1
            prev = (r, off)
        return ca.DM.triplet(rows_i, cols_i, vals, n, self.n_x)

    def _build(self, options) -> ca.Function:
        pr = self.problem
        x = ca.MX.sym("x", self.n_x)
        p, b = x[:self.n_p], x[self.n_p:self.n_theta]
        v = self.profile.directions(p) if self.n_p else ca.DM(self.profile.directions(p))
        # each link's direction normalised (|p_i| a gauge, as in ``insertion``)
        u = ca.vertcat(*[v[3 * i:3 * i + 3] / ca.norm_2(v[3 * i:3 * i + 3]) for i in range(pr.robot.n_links)])
        idx = np.concatenate([np.arange(3 * (r - 1), 3 * r) for r in self.rows])
        rot = np.kron(np.eye(len(self.rows)), pr.base_rotation.T) / self._s
        B = ca.DM(rot @ self.fields.c[idx])
        if self.n_b:
            B = B + ca.mtimes(ca.DM(rot @ self.fields.T[idx]), b)
        cols, consts, keep = self._gather()
        pool = ca.vertcat(x, self._m_scale * u, B, ca.DM(consts))
        inputs = ca.reshape(pool[cols.T.reshape(-1).tolist()], SEGMENT_INPUTS, cols.shape[1])
        residuals = ca.reshape(self._segment_function().map(cols.shape[1])(inputs), -1, 1)[keep]
        A, c = self._path_map()
        f = 0.5 * ca.sumsqr(ca.mtimes(A, x) + ca.DM(c)) if A.size1() else 0
        terms, field_cons, _, gauge_start = design_terms(pr, self.fields, self.profile, p, b, ca.MX.sym)
        g = ca.vertcat(residuals, ca.mtimes(self._continuity_map(), x), *[e for e, _, _ in field_cons])
        # expanded to SX: the sparsity and derivatives of the mapped segments are then
        # found in one pass over scalar operations (measured: 4.5 s against 27 s in MX
        # for 150 segments)
        return ca.nlpsol("transcription", "ipopt", {"x": x, "f": f + terms, "g": g, "p": gauge_start},
                         {**options, "expand": True})

    def _row_weights(self) -> dict:
        """Per transcribed row, the factor on its follow-the-leader residuals: the rows it
        stands for (so the path cost weighs the insertion as ``insertion``'s does)."""
        out, prev = {}, 0
        design_rows = {t * self.problem.segments_per_link for t in self.problem.design_step_list}
        for r in self.rows:
            out[r] = 1.0 if r in design_rows else float(np.sqrt(r - prev))
            prev = r
        return out

    def _constraint_bounds(self):
        n_eq = sum(ROW_SIZE * r - 10 for r in self.rows)
        lo, hi = [np.zeros(n_eq)], [np.zeros(n_eq)]
        r_prev = 0
        for r in self.rows:  # continuity
            lim = CONTINUITY_RAD_PER_ROW * (r - r_prev)
            lo.append(np.full(3 * r, -lim))
            hi.append(np.full(3 * r, lim))
            r_prev = r
        if self.fields.n_vars:
            C, _ = self.fields.distinct_changes()
            dB = self.problem.max_field_change_T
            lo.append(np.full(len(C), -dB))
            hi.append(np.full(len(C), dB))
        return np.concatenate(lo), np.concatenate(hi)

    # ----------------------------------------------------------------- numeric side
    def initial_guess(self, theta) -> tuple[np.ndarray, object]:
        """x at design theta from its replay (the continuation's rows, their recursions)."""
        theta = np.asarray(theta, dtype=float)
        ev = self.model.evaluate(theta)
        x = np.zeros(self.n_x)
        x[:self.n_theta] = theta
        u = self.model.directions(theta)
        fields = self.fields.row_fields(theta[self.n_p:])
        for r, off in self.layout:
            q = ev.replay.frames[r - 1].joint_angles_rad
            segs = np.arange(self.n_total - r, self.n_total)
            m = self._m_scale * u[self._link_of[segs]]
            k = self._k.reshape(-1, 3)[segs]
            B = self.problem.base_rotation.T @ fields[r - 1] / self._s
            a, bb = model.hessian_generators(q, k, m, B)[:2]
            D, Cm, P = model.ldl_recursion(a, bb, k, self.margin)
            packed = np.array([[Pe[i, j] for i, j in model_symbolic.PACKED] for Pe in P[1:]] + [[0.0] * 10])
            R, M = _lifted_chain_values(q, m)
            chunks = np.hstack([q, R.reshape(r, 9), M.reshape(r, 3), np.maximum(D, PIVOT_FLOOR).reshape(r, 3),
                                Cm.reshape(r, 12), packed.reshape(r, 30)]).reshape(-1)
            x[off:off + ROW_SIZE * r - 10] = chunks[:-10]
        return x, ev

    def row_angles(self, x) -> dict:
        """Per transcribed row, its joint angles (r, 3) in x."""
        x = np.asarray(x)
        return {r: np.array([x[off + SEGMENT_SIZE * i:off + SEGMENT_SIZE * i + 3] for i in range(r)])
                for r, off in self.layout}

    def branch_deviation_deg(self, x, replay) -> float:
        """Largest |q_transcribed - q_replayed| over the transcribed rows [deg]."""
        return float(np.degrees(max(np.max(np.abs(q - replay.frames[r - 1].joint_angles_rad))
                                    for r, q in self.row_angles(x).items())))

    def solve(self, theta0):
        """(x, objective, success, iterations, status) from the replay of design theta0."""
        theta0 = np.clip(np.asarray(theta0, dtype=float), -1.0, 1.0)
        x0, _ = self.initial_guess(theta0)
        sol = self.solver(x0=x0, lbx=self.lbx, ubx=self.ubx, lbg=self.lbg, ubg=self.ubg,
                          p=theta0[[self.gauge]] if self.gauge is not None else [])
        stats = self.solver.stats()
        return (np.array(sol["x"]).reshape(-1), float(sol["f"]), bool(stats["success"]),
                int(stats.get("iter_count", -1)), str(stats["return_status"]))


class TranscriptionFormulation(InsertionFormulation):
    """Stage 1 as ``insertion``; stage 2 the simultaneous transcription (IPOPT, exact
    Hessian); with ``[robust]``, ``insertion``'s active-scenario passes from its design."""

    name, solver, default_starts, default_budget = "transcription", "ipopt", 8, DEFAULT_BUDGET
    models_gravity = False  # the transcribed equilibrium has the magnetic and elastic terms only

    def __init__(self, problem, conditions=None):
        super().__init__(problem, conditions)
        self.transcription = TranscriptionNLP(problem, self.fields, self.profile,
                                              max_iter=problem.max_evaluations or DEFAULT_BUDGET)

    def solve(self, start):
        x, f, ok, iters, status = self.transcription.solve(self.stage1_theta(start))
        theta = x[:self.transcription.n_theta]
        replay = self.transcription.model.evaluate(theta).replay
        info = {"branch_deviation_deg": self.transcription.branch_deviation_deg(x, replay)}
        result = self._result(theta, f, ok, iters, status, info)
        if self.lumen_designed and len(self.conditions) == 1:  # as insertion's nominal design
            result = self._lumen_pass(result)
        return result
