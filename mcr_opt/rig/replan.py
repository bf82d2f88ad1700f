"""Re-planning the rest of an insertion from where the robot really is (docs/closed_loop.md).

Once the closed loop knows the base pose (and the field's offset and gain), the
schedule's fields are no longer the best ones: they were designed for a robot that
enters at the nominal insertion point. :func:`replan` finds corrections of the fields
for the remaining rows that put the twin's points on the path, the design's own targets
(docs/design.md): at every whole-link insertion the link ends on the path points, and
between them, weighted 0.3, the points one link length apart back from the tip on the
path polyline (follow-the-leader), all seen from the estimated base pose.

The corrections are piecewise linear in the row: one value (3 components, sent field)
at the current row and at every remaining whole-link row, constant after the last,
which is the design's own field parametrization warm-started at zero (the design's
schedule). The twin replays the remaining rows by continuation from its current state
(rig order: field, then advance); the Jacobian of every target point with respect to
the knots is exact at each row's equilibrium, ``dq/dc = -H^-1 dg/dB dB/dc`` (the
implicit-function theorem, as in the design model). A few damped Gauss-Newton
iterations, each step accepted only if the replayed cost falls and every row stays at
least ``margin`` stable (the smallest Hessian eigenvalue / k_bar); a plan that does
not improve on the schedule is not used.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .. import model
from ..model import polyline_point
from ..replay.lapack import min_eigenvalue
from ..replay.chain import equilibrium

MM = 1e-3


@dataclass
class Plan:
    """A re-plan from row ``first_row`` on: per remaining row the field correction (sent
    field minus the feed-forward one, world T) and the twin's predicted arc points
    (nominal frame), the cost before and after (rms target error, mm)."""

    first_row: int
    corrections_T: np.ndarray  # (rows, 3)
    predicted: list  # per row: (n_arcs, 3) nominal frame [m]
    cost_before_mm: float
    cost_after_mm: float
    iterations: int
    compute_s: float

    def to_log(self) -> dict:
        return {"replan_from_row": self.first_row, "replan_cost_before_mm": self.cost_before_mm,
                "replan_cost_after_mm": self.cost_after_mm, "replan_iterations": self.iterations,
                "replan_s": self.compute_s}


def arc_weights(lengths, arcs) -> np.ndarray:
    """W (len(arcs), n_points) with ``W @ chain_points`` the chain's points at these arcs
    from its base (linear along the straight segments, so exact)."""
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    W = np.zeros((len(arcs), len(cum)))
    for i, a in enumerate(arcs):
        a = min(max(float(a), 0.0), cum[-1])
        j = min(int(np.searchsorted(cum, a, side="right")) - 1, len(cum) - 2)
        t = (a - cum[j]) / (cum[j + 1] - cum[j])
        W[i, j], W[i, j + 1] = 1.0 - t, t
    return W


def path_targets(path_nominal_m, link_length: float, insertions, w_between: float = 0.3):
    """Per row: (arcs from the base, target points (nominal frame), weights): the
    design's targets (module docstring)."""
    out = []
    for s in insertions:
        whole = abs(s / link_length - round(s / link_length)) < 1e-6 and round(s / link_length) >= 1
        weight = 1.0 if whole else w_between
        arcs = [a for a in (s - j * link_length for j in range(int(np.floor(s / link_length + 1e-9)) + 1))
                if a > 1e-9]
        pts = np.array([polyline_point(path_nominal_m, link_length, a) for a in arcs]).reshape(-1, 3)
        out.append((np.array(arcs), pts, np.full(len(arcs), np.sqrt(weight / max(len(arcs), 1)))))
    return out


class PlanTwin:
    """The controller's twin frozen at one estimate (base pose, field offset and gain),
    so that a plan can be made while the controller goes on (a copy, never shared)."""

    def __init__(self, twin, R0, pose, theta, spacing_m: float):
        self.twin, self.R0, self.pose, self.theta = twin, np.asarray(R0, dtype=float), pose.copy(), theta.copy()
        self.spacing = spacing_m
        self.to_base = self.pose.rotation.T @ self.R0.T  # world -> the twin's base frame

    def B_base(self, B_sent) -> np.ndarray:
        return self.to_base @ (self.theta[3] * np.asarray(B_sent) + self.theta[:3])

    def settle(self, q, insertion, B_sent):
        n, f = self.twin.layout(insertion)
        q = self.twin.grow(q, n)
        if n == 0:
            return q, np.zeros((0, 0))
        k, m, _ = self.twin.arrays(n, f)
        q, H, _ = equilibrium(q, k, m, self.B_base(B_sent), self.twin.k_bar, max_iter=30)
        return q, H


def replan(ptwin: PlanTwin, q0, insertion0: float, first_row: int, rows, B_ff, targets, *,
           link_length: float, max_field_T, iterations: int = 3, margin: float = 1.0,
           regularization_mm_per_mT: float = 0.05, max_correction_T: float = 8e-3) -> Plan | None:
    """Corrections for rows ``first_row..`` (see the module docstring).

    ``rows``: the remaining rows' insertions; ``B_ff``: their feed-forward fields (sent
    field whose effect is the schedule's, world T): the plan starts from them (zero
    correction, the design); ``targets``: :func:`path_targets` of those rows. Returns
    None when that start is not improved on."""
    t0 = time.perf_counter()
    rows = [float(s) for s in rows]
    B_ff = np.asarray(B_ff, dtype=float).reshape(-1, 3)
    knots = [0] + [j for j, s in enumerate(rows) if j > 0 and abs(s / link_length - round(s / link_length)) < 1e-6]
    K = len(knots)
    # hat functions of the rows over the knots (constant after the last knot)
    Phi = np.zeros((len(rows), K))
    for j in range(len(rows)):
        if j >= knots[-1]:
            Phi[j, -1] = 1.0
            continue
        i = int(np.searchsorted(knots, j, side="right")) - 1
        a, b = knots[i], knots[i + 1]
        Phi[j, i], Phi[j, i + 1] = (b - j) / (b - a), (j - a) / (b - a)
    reg = regularization_mm_per_mT * 1e3  # mm of cost per tesla of correction
    limit = np.broadcast_to(np.asarray(max_field_T, dtype=float), (3,))

    def fields(c):
        return np.clip(B_ff + Phi @ c.reshape(K, 3), -limit, limit)

    def run(c, jacobian: bool):
        """(residuals, Jacobian or None, predicted arc points per row, smallest eigenvalue)."""
        Bs = fields(c)
        q, s_prev = np.asarray(q0, dtype=float).reshape(-1, 3), insertion0
        res, jac, pred, eig_min = [], [], [], np.inf
        for j, s in enumerate(rows):
            time.sleep(0)  # a plan runs beside the loop: let its thread have the interpreter
            q, _ = ptwin.settle(q, s_prev, Bs[j])
            q, H = ptwin.settle(q, s, Bs[j])
            s_prev = s
            n, f = ptwin.twin.layout(s)
            if n == 0:
                pred.append(np.zeros((0, 3)))
                continue
            k, m, lengths = ptwin.twin.arrays(n, f)
            eig_min = min(eig_min, float(min_eigenvalue(H)) / ptwin.twin.k_bar)
            arcs_tr = ptwin.spacing * np.arange(1, int(np.floor(s / ptwin.spacing + 1e-9)) + 1)
            arcs, target, w = targets[j]
            W = arc_weights(lengths, np.concatenate([arcs, arcs_tr]))
            pts_base = W @ model.chain_points(q, lengths)
            seen = ptwin.pose.to_nominal(pts_base)
            pred.append(seen[len(arcs):])
            res.append((w[:, None] * (seen[:len(arcs)] - target)).reshape(-1) / MM)
            if jacobian:
                _, _, dg_dB, dP = model.equilibrium_sensitivities(q, k, m, ptwin.B_base(Bs[j]), lengths)
                rhs = dg_dB @ (ptwin.to_base * ptwin.theta[3]) @ np.kron(Phi[j][None, :], np.eye(3))
                try:
                    dq = -np.linalg.solve(H, rhs)
                except np.linalg.LinAlgError:
                    dq = -np.linalg.lstsq(H, rhs, rcond=None)[0]
                dPw = np.einsum("ip,pkj->ikj", W[:len(arcs)], dP)  # (n_arcs, 3, 3n)
                J = np.einsum("ab,ibj->iaj", ptwin.pose.rotation, dPw).reshape(-1, 3 * n) @ dq
                jac.append(np.repeat(w, 3)[:, None] * J / MM)
        r = np.concatenate(res) if res else np.zeros(0)
        J = np.vstack(jac) if jacobian and jac else None
        return r, J, pred, eig_min

    def cost(r, c):
        return float(r @ r + (reg * c) @ (reg * c))

    c_zero = c = np.zeros(3 * K)
    r, J, pred, eig0 = run(c, True)
    r0, best = r, (cost(r, c), c, pred)
    done = 0
    for _ in range(iterations):
        if J is None or not len(r):
            break
        A = J.T @ J + reg**2 * np.eye(3 * K)
        A += 1e-3 * np.trace(A) / len(A) * np.eye(3 * K)
        dc = -np.linalg.solve(A, J.T @ r + reg**2 * c)
        accepted = False
        for t in (1.0, 0.5, 0.25):
            c_try = np.clip(c + t * dc, -max_correction_T, max_correction_T)
            r_try, J_try, pred_try, eig_try = run(c_try, True)
            if cost(r_try, c_try) < cost(r, c) and eig_try >= min(margin, eig0):
                c, r, J, pred, accepted = c_try, r_try, J_try, pred_try, True
                break
        done += 1
        if not accepted:
            break
        if cost(r, c) < best[0]:
            best = (cost(r, c), c, pred)
    n_res = max(len(r0) // 3, 1)
    before = float(np.sqrt(cost(r0, c_zero) / n_res))
    after = float(np.sqrt(best[0] / n_res))
    if best[1] is c_zero:
        return None
    return Plan(first_row, Phi @ best[1].reshape(K, 3), best[2], before, after, done, time.perf_counter() - t0)
