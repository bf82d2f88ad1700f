"""The retraction's fields, designed (``solve --retract``; docs/design.md, "Retraction").

With the magnetization fixed (the insertion's design), one free field per retraction
row: row k sets its field, then withdraws the base by one increment (the rig's order,
docs/replay.md, "Retraction"), starting from the insertion's last equilibrium. The NLP
is the insertion's (:mod:`.insertion`) with the fields as the only variables:

    variables    b: every retraction row's field, scaled by the coil limit (bounds +-1);
    model        each row's stable equilibrium by continuation from the previous row, on
                 the replay's own robot continuing from the insertion's end
                 (:meth:`~mcr_opt.replay.chain.Replayer.withdraw`), with exact
                 implicit-function sensitivities (:mod:`.insertion_model`'s pieces);
    objective    follow-the-leader backwards: at every row the robot's tip and the points
                 every link length back from it on the path at the same arc length
                 (weight 1 at whole links, 0.3 between, as the insertion), plus a
                 smoothness term (15 mT of change costs like 1 mm) and the insertion's
                 tie-break toward weaker fields;
    constraints  every row's smallest Hessian eigenvalue >= the insertion's margin, the
                 per-link joint-angle change from the previous row <= the insertion's jump
                 limit (a withdrawn segment drops out of the comparison), and the field
                 change per row <= ``[field] max_change_mT_per_row`` (the first from the
                 insertion's last field).

It starts from the insertion run backwards (:func:`~mcr_opt.replay.retraction.reversed_schedule`),
which is feasible wherever the insertion was, and the design replaces it only when its
replay is stable at every row and no worse by the objective.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .. import model
from ..replay.chain import Replayer, new_evaluator, run_rows
from ..replay.retraction import REVERSED, DESIGNED, Retraction, reversed_schedule
from ..solution import retraction_document
from .chain import chain_design
from .eigen import eigen_directional
from .insertion import INSERTION_IPOPT, TIKHONOV, _ModelFunction, row_margin
from .insertion_model import _gradient_sensitivity, _point_sensitivity, link_slices, path_residuals, row_targets
from .paths import path_points_base, path_points_world
from .solver_options import ipopt_options

# The retraction still bounds the RMS joint-angle change per link and row (its model was
# not moved to the insertion's per-joint bound): the 6 deg it was designed and measured with.
RMS_JUMP_LIMIT_RAD = np.radians(6.0)

MM = 1e-3
W_BETWEEN = 0.3  # weight of the rows between whole links (the insertion model's)
# Field change that costs like 1 mm of path error. The per-row change limit already bounds
# the changes; this term only breaks ties. At the insertion's 1.5 mT per mm it outweighed
# the path (bile duct, measured: the path cost rose from 8.1 to 9.3 mm^2 as the changes
# were smoothed); at 15 the path cost is within 2 % of leaving it out (2.24 against 2.21).
FIELD_STEP_MT_PER_MM = 15.0
RETRACTION_IPOPT = {**INSERTION_IPOPT, "max_iter": 40}


@dataclass
class RetractionEval:
    residuals: np.ndarray  # [mm]
    eig: np.ndarray  # rows with something out
    jump: np.ndarray  # per (row, link out) [rad^2]
    frames: list
    J_residuals: np.ndarray | None = None
    J_eig: np.ndarray | None = None
    J_jump: np.ndarray | None = None


class RetractionModel:
    """The retraction's rows as a function of their fields, from the insertion's end."""

    def __init__(self, problem, directions, insertion_schedule, w_between: float = W_BETWEEN):
        robot = problem.robot
        self.problem = problem
        self.S = S = problem.segments_per_link
        self.design = chain_design(problem, directions)
        self.n_total = robot.n_links * S
        self.path_world = path_points_world(problem)
        self.k_bar = self.design.k_bar
        self.scale = problem.max_field_T
        self.R0 = np.asarray(problem.base_rotation, dtype=float)
        self.insertion_schedule = [(float(s), np.asarray(B, dtype=float)) for s, B in insertion_schedule]
        self.robot = Replayer(self.design, S)
        self.insertion = run_rows(self.robot, self.insertion_schedule, self.path_world)
        self.start = self.robot.snapshot()
        self.B_end = self.insertion_schedule[-1][1]
        n_end = self.robot.chain.n_free
        self.n_free = list(range(n_end - 1, -1, -1))  # free segments after each row
        seg = robot.link_length_m / S
        self.insertions_m = [n * seg for n in self.n_free]
        self.rows = len(self.n_free)
        self.n_theta = 3 * self.rows
        self._path_base = path_points_base(problem)
        self.targets = [self._targets(n, w_between) for n in self.n_free]
        self.n_res = sum(3 * len(t) for t in self.targets)
        self.eig_rows = [k for k, n in enumerate(self.n_free) if n > 0]
        self.jump_slices = [(k, sl) for k, n in enumerate(self.n_free) if n > 0 for sl in self._link_slices(n)]
        self.n_jump = len(self.jump_slices)
        self._cache: dict = {}

    def _targets(self, n: int, w_between: float):
        """The follow-the-leader targets of a row with n free segments (weight 1 at whole links)."""
        return row_targets(self.problem, self._path_base, n, self.S, 1.0 if n % self.S == 0 else w_between)

    def _link_slices(self, n: int) -> list[slice]:
        return link_slices(n, self.S, self.problem.robot.n_links)

    def schedule(self, b) -> list[tuple[float, np.ndarray]]:
        F = self.scale * np.asarray(b, dtype=float).reshape(self.rows, 3)
        return [(s, F[k].copy()) for k, s in enumerate(self.insertions_m)]

    def start_variables(self, rows) -> np.ndarray:
        """b reproducing field-first retraction ``rows`` (e.g. the insertion run backwards):
        each row takes the field of the last of ``rows`` at its insertion (clipped to the
        coil limit)."""
        b = np.zeros((self.rows, 3))
        for k, s in enumerate(self.insertions_m):
            same = [B for s_r, B in rows if abs(s_r - s) < 1e-9]
            b[k] = (same[-1] if same else min(rows, key=lambda r: abs(r[0] - s))[1]) / self.scale
        return np.clip(b.reshape(-1), -1.0, 1.0)

    def replay(self, b) -> Retraction:
        self.robot.restore(self.start)
        result = run_rows(self.robot, self.schedule(b), self.path_world, withdraw=True)
        return Retraction(DESIGNED, self.insertion, result, self.problem.robot.link_length_m, self.path_world)

    def evaluate(self, b, jacobian: bool = False) -> RetractionEval:
        key = np.asarray(b, dtype=float).tobytes()
        hit = self._cache.get(key)
        if hit is not None and (hit.J_residuals is not None or not jacobian):
            return hit
        if len(self._cache) > 4:
            self._cache.clear()
        frames = self.replay(b).result.frames
        res = path_residuals(frames, self.targets, self.n_res)
        eig = np.array([frames[k].min_hessian_eig for k in self.eig_rows])
        q_before = [self.start[0]] + [f.joint_angles_rad for f in frames[:-1]]
        jump = np.array([np.mean((frames[k].joint_angles_rad[sl] - q_before[k][1:][sl]) ** 2)
                         for k, sl in self.jump_slices])
        ev = RetractionEval(res, eig, jump, frames)
        if jacobian:
            self._jacobians(ev)
        self._cache[key] = ev
        return ev

    def _jacobians(self, ev: RetractionEval):
        S, n_total, n_theta, R0 = self.S, self.n_total, self.n_theta, self.R0
        seg = self.problem.robot.link_length_m / S
        J_res = np.zeros((self.n_res, n_theta))
        J_eig = np.zeros((len(self.eig_rows), n_theta))
        J_jump = np.zeros((self.n_jump, n_theta))
        chain = new_evaluator()
        fn = eigen_directional(n_total)
        jumps: dict = {}
        for j, (k, sl) in enumerate(self.jump_slices):
            jumps.setdefault(k, []).append((j, sl))
        eig_index = {k: i for i, k in enumerate(self.eig_rows)}
        i, dq_prev = 0, np.zeros((3 * len(self.start[0]), n_theta))  # the insertion's end: fixed
        for k, (frame, targets) in enumerate(zip(ev.frames, self.targets)):
            n = self.n_free[k]
            if n == 0:
                break
            links = np.arange(n_total - n, n_total) // S
            kk = self.design.joint_stiffness[links] * S
            m = self.design.moments_body_Am2[links] / S
            B_base = R0.T @ frame.field_T
            q = frame.joint_angles_rad
            dB = np.zeros((3, n_theta))
            dB[:, 3 * k:3 * k + 3] = R0.T * self.scale
            axes, rots = model.elementary_frames(q)
            _, _, H = chain.derivatives(q, kk, m, B_base)
            M = model._moment_terms(q, m, B_base, frames=(axes, rots))[1]
            rhs = _gradient_sensitivity(axes, rots, M, B_base, np.zeros((3 * n, n_theta)), dB)
            dq = np.zeros((3 * n, n_theta))
            dq[:, 3 * k:3 * k + 3] = -np.column_stack([H.solve(rhs[:, 3 * k + c]) for c in range(3)])
            points = model.points_from_rotations(rots, seg)
            for col, world, w in targets:
                J_res[i:i + 3] = w * (R0 @ _point_sensitivity(axes, points, col, dq)) / MM
                i += 3
            _, v, _ = H.min_eigenpair()
            v = v / np.linalg.norm(v)
            pad = lambda a, fill: np.vstack([np.asarray(a).reshape(-1, 3), np.full((n_total - n, 3), fill)]).reshape(-1)
            _, dc_dq, _, dc_dB = (np.array(o).reshape(-1) for o in fn(pad(q, 0.0), pad(m, 0.0), pad(kk, 1.0),
                                                                      B_base, pad(v, 0.0)))
            J_eig[eig_index[k]] = (dc_dq[:3 * n] @ dq + dc_dB @ dB) / self.k_bar
            q_prev = ev.frames[k - 1].joint_angles_rad if k else self.start[0]
            delta = (q - q_prev[1:]).reshape(n, 3)
            d_delta = (dq - dq_prev[3:]).reshape(n, 3, n_theta)
            for j, sl in jumps.get(k, []):
                part = delta[sl]
                J_jump[j] = 2.0 / part.size * np.einsum("sa,sat->t", part, d_delta[sl])
            dq_prev = dq
        ev.J_residuals, ev.J_eig, ev.J_jump = J_res, J_eig, J_jump


class RetractionNLP:
    """The retraction's fields as one IPOPT NLP (the insertion NLP's kind)."""

    def __init__(self, model: RetractionModel, *, margin: float, jump_limit_rad: float = RMS_JUMP_LIMIT_RAD,
                 max_iter: int | None = None):
        self.model = m = model
        n_eig = len(m.eig_rows)
        self.n_out = m.n_res + n_eig + m.n_jump
        self._fn = _ModelFunction("retraction_model", self)
        b = ca.MX.sym("b", m.n_theta)
        y = self._fn(b)
        f = 0.5 * ca.sumsqr(y[:m.n_res])
        # the field change of every row from the one before (the first from the insertion's end) [T]
        C = m.scale * (np.eye(m.n_theta) - np.eye(m.n_theta, k=-3))
        c0 = np.zeros(m.n_theta)
        c0[:3] = -m.B_end
        change = ca.mtimes(ca.DM(C), b) + ca.DM(c0)
        self._change = lambda x: C @ np.asarray(x, dtype=float) + c0
        f += 0.5 * ca.sumsqr(change / (FIELD_STEP_MT_PER_MM * 1e-3))
        f += 0.5 * TIKHONOV * ca.sumsqr(b)
        dB = m.problem.max_field_change_T
        g = ca.vertcat(y[m.n_res:m.n_res + n_eig], y[m.n_res + n_eig:], change)
        self.lbg = np.concatenate([np.full(n_eig, margin), np.full(m.n_jump, -np.inf), np.full(m.n_theta, -dB)])
        self.ubg = np.concatenate([np.full(n_eig, np.inf), np.full(m.n_jump, jump_limit_rad ** 2),
                                   np.full(m.n_theta, dB)])
        opts = {**RETRACTION_IPOPT, "max_iter": max_iter or RETRACTION_IPOPT["max_iter"]}
        self.solver = ca.nlpsol("retraction", "ipopt", {"x": b, "f": f, "g": g}, ipopt_options(m.problem, **opts))
        self._objective = ca.Function("objective", [b], [f])

    def values(self, b) -> np.ndarray:
        ev = self.model.evaluate(b)
        return np.concatenate([ev.residuals, ev.eig, ev.jump])

    def jacobian(self, b) -> np.ndarray:
        ev = self.model.evaluate(b, jacobian=True)
        return np.vstack([ev.J_residuals, ev.J_eig, ev.J_jump])

    def objective(self, b) -> float:
        return float(self._objective(b))

    def feasible(self, b, tol: float = 1e-6) -> bool:
        """Every constraint holds at ``b`` (to ``tol`` relative): what IPOPT reports as
        acceptable may not, and the rig is not to get a row beyond a limit."""
        g = np.concatenate([self.values(b)[self.model.n_res:], self._change(b)])
        slack = tol * np.maximum(1.0, np.abs(np.where(np.isfinite(self.lbg), self.lbg, self.ubg)))
        return bool(np.all(g >= self.lbg - slack) and np.all(g <= self.ubg + slack))

    def solve(self, b0):
        b0 = np.clip(np.asarray(b0, dtype=float), -1.0, 1.0)
        sol = self.solver(x0=b0, lbx=-1.0, ubx=1.0, lbg=self.lbg, ubg=self.ubg)
        stats = self.solver.stats()
        return (np.array(sol["x"]).reshape(-1), float(sol["f"]), bool(stats["success"]),
                int(stats.get("iter_count", -1)), str(stats["return_status"]))


def design_retraction(problem, directions, insertion_schedule, *, max_iter: int | None = None) -> dict:
    """The solution's ``retraction`` value (docs/file-formats.md) for a finished insertion
    design: the designed schedule (or the insertion run backwards, when the design does not
    beat it), how it was made, and both replays' metrics."""
    t0 = time.perf_counter()
    m = RetractionModel(problem, directions, insertion_schedule)
    reversed_rows = reversed_schedule(m.insertion_schedule)
    reference = Retraction(REVERSED, m.insertion, _replay_rows(m, reversed_rows), m.design.link_length_m,
                           m.path_world)
    if problem.fixed_field_T is not None:  # the rig holds one field: nothing to design
        return retraction_document(reversed_rows, source=REVERSED, design=None, metrics=reference.metrics(),
                                   reversed_metrics=reference.metrics(),
                                   insertion_metrics=reference.metrics(m.insertion))
    nlp = RetractionNLP(m, margin=row_margin(problem), max_iter=max_iter)
    b0 = m.start_variables(reversed_rows)
    b, f, ok, iters, status = nlp.solve(b0)
    designed = m.replay(b)
    f0 = nlp.objective(b0)
    accepted = bool(designed.result.stable_throughout and f <= f0 and nlp.feasible(b))
    chosen = designed if accepted else reference
    rows = m.schedule(b) if accepted else reversed_rows
    return retraction_document(
        rows, source=DESIGNED if accepted else REVERSED,
        design={"solver": "ipopt", "field_parametrization": "rows", "status": status, "converged": ok,
                "iterations": iters, "objective": f, "objective_reversed": f0, "accepted": accepted,
                "margin": row_margin(problem), "solve_time_s": time.perf_counter() - t0},
        metrics=chosen.metrics(), reversed_metrics=reference.metrics(),
        insertion_metrics=reference.metrics(m.insertion))


def _replay_rows(m: RetractionModel, rows):
    m.robot.restore(m.start)
    return run_rows(m.robot, rows, m.path_world, withdraw=True)


def retraction_table(doc: dict) -> str:
    """What ``solve --retract`` prints: the insertion, the insertion run backwards and the
    retraction written, by their follow-the-leader errors and stability."""
    d = doc["design"]
    head = (f"retraction: {doc['source']}" + ("" if d is None else
            f" (IPOPT {d['iterations']} iterations, {d['status']}, {d['solve_time_s']:.1f} s; "
            f"objective {d['objective']:.3g} against {d['objective_reversed']:.3g} reversed"
            + ("" if d["accepted"] else "; not better: the reversed insertion kept") + ")"))
    lines = [head, f"{'':>10} {'mean':>7} {'max':>7}  {'whole links':<32} {'stable':>6} {'min eig':>8}",
             f"{'':>10} {'[mm]':>7} {'[mm]':>7}  {'[mm]':<32}"]
    for label, key in (("insertion", "insertion_metrics"), ("reversed", "reversed_metrics"), ("written", "metrics")):
        mt = doc[key]
        steps = " ".join(f"{e:.2f}" for e in mt["step_mean_error_mm"])
        lines.append(f"{label:>10} {mt['mean_path_error_mm']:7.3f} {mt['max_path_error_mm']:7.3f}  {steps:<32} "
                     f"{'yes' if mt['stable_throughout'] else 'NO':>6} {mt['min_hessian_eig']:8.3f}")
    return "\n".join(lines)
