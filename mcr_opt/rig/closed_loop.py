"""Closed-loop field correction from the measured centreline (docs/closed_loop.md).

The robot model here is the replay's segmented chain (S segments per link, the same
physics as :mod:`mcr_opt.replay.chain`) run as a *twin* of the real robot inside the
controller. At every row the controller

1. **measures**: the tracker's points (base frame, every ``spacing`` of arc from the
   insertion point) are compared with the twin's chain at the same arc lengths;
2. **estimates the rig's error** with an extended information filter on four constant
   parameters ``theta = (d_x, d_y, d_z, s)``: the field the robot really feels is taken
   as ``B_eff = s * B_sent + d`` (world frame). ``d`` is a stray field / coil offset;
   ``s`` a gain, and, since only M/E matters (docs/findings.md), also a stiffness error (a
   robot 10 % stiffer behaves exactly as one in a field 1/1.1 as strong). The Jacobian of
   the measured points w.r.t. theta is the model's exact one at the twin's equilibrium:
   ``dq/dB = -H^-1 dg/dB`` and the point Jacobians ``dP/dq``
   (:func:`mcr_opt.model.equilibrium_sensitivities`). The estimate accumulates over
   the run, so errors that are constant (docs/findings.md, the flip) are known before they snap the robot;
3. **estimates the state**: if the twin's shape does not explain the points (the robot
   took another branch, or the twin drifted), a few Gauss-Newton iterations fit the joint
   angles to the points from the twin's state, and the twin is re-seated on the
   equilibrium nearest to that fit;
4. **corrects the field**: feed-forward, the field that makes ``B_eff`` equal to the
   scheduled field (``(B_sched - d) / s``), plus a damped Gauss-Newton step on the
   remaining error between the twin's predicted shape after this row and the reference
   (the design's own nominal replay at this row, and at the next rows' targets that this
   row's field moves), using the same sensitivities. The correction's change per row is
   limited (``max_step_T``) on every path - correcting, a current limit that binds, and
   :meth:`ClosedLoopController.fallback`, which ramps a correction back to the schedule
   when a row has no usable measurement - every field component is clipped to the coil
   limit, and the caller's current check must accept the result.

The tracker reports in the *nominal* base frame; the robot may enter elsewhere. The
filter therefore also estimates the base pose (:class:`~mcr_opt.rig.base_pose.BasePose`:
offset and rotation of the true base frame in the nominal one; the twin lives in its
own frame, sees the field turned and is seen moved), the first link's points fixing it
alone; once the pose is known and off, the remaining rows are re-planned from it
(:mod:`mcr_opt.rig.replan`, in a thread beside the loop), and the plan's correction and
predicted shapes become the feed-forward and the reference.

Every stage of the arithmetic is checked finite (:class:`NonFinite`); a failed step
leaves the estimator as it was.

The insertion is never changed. Units inside: SI (m, T, rad); log values in mm and mT.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .. import model
from ..replay.chain import ChainDesign, Replayer, equilibrium
from ..replay.segments import FreeChain, arc_weights
from .base_pose import BasePose
from .replan import PlanTwin, path_targets, replan
from ..arcs import resample_arcs  # noqa: F401 - the 1 mm stations (also imported from here)

MM = 1e-3


class NonFinite(FloatingPointError):
    """A stage of the controller's arithmetic gave a value that is not finite."""


class NoSafeField(ArithmeticError):
    """No field keeps both the coil limits and the row limit of the correction."""


def _require_finite(where: str, *values) -> None:
    for v in values:
        if not np.all(np.isfinite(np.asarray(v, dtype=float))):
            raise NonFinite(f"{where} is not finite")


@dataclass
class Correction:
    """What the controller proposes for one row (all fields world frame, T)."""

    field_T: np.ndarray  # to send
    scheduled_T: np.ndarray
    fit_error_mm: float | None  # rms distance of the state estimate's points to the measured ones
    twin_error_mm: float | None  # the same for the twin before the update (the innovation); None: no measurement
    resynced: bool  # the twin was re-seated on the measured shape
    offset_T: np.ndarray  # current estimate of d
    scale: float  # current estimate of s
    predicted_error_mm: float | None  # predicted rms error to the reference after this row
    limited: list = field(default_factory=list)  # which limits acted
    compute_s: float = 0.0
    base_pose: dict = field(default_factory=dict)  # BasePose.to_log: the estimate and its sigma

    def to_log(self) -> dict:
        return {"scheduled_field_T": self.scheduled_T.tolist(),
                "correction_T": (self.field_T - self.scheduled_T).tolist(),
                "fit_error_mm": self.fit_error_mm, "twin_error_mm": self.twin_error_mm,
                "resynced": self.resynced, "offset_estimate_mT": (self.offset_T * 1e3).tolist(),
                "scale_estimate": self.scale, "predicted_error_mm": self.predicted_error_mm,
                "limited": self.limited, "compute_s": self.compute_s, **self.base_pose}


class ClosedLoopController:
    """Estimator and controller for one run (see the module docstring).

    ``schedule``: rows (insertion_m, field_T world). ``max_field_T``: per-axis coil limit.
    ``allowed(field_T) -> bool``: the rig's current check (the currents as they will be
    sent); ``max_step_T``: largest change of the correction per row and axis.
    """

    def __init__(self, design: ChainDesign, schedule, *, max_field_T, allowed=None, segments_per_link: int = 10,
                 spacing_m: float = 1e-3, noise_m: float = 0.2e-3, max_step_T: float = 2e-3,
                 offset_prior_T: float = 1e-3, scale_prior: float = 0.15, damping: float = 0.3,
                 horizon: int = 3, resync_factor: float = 4.0, margin: float = 1.0,
                 margin_weight_m: float = 5e-3, base_offset_prior_m: float = 2e-3,
                 base_rotation_prior_rad: float = float(np.radians(5.0)), path_points_m=None,
                 replan_mode: str = "thread", replan_every_rows: int = 5, replan_sigma_m: float = 0.3e-3,
                 replan_sigma_rad: float = float(np.radians(1.5)), pose_first_m: float | None = None,
                 frame_check=None):
        """``frame_check``: a :class:`~mcr_opt.rig.frame_judge.RobotFrameCheck` the runner
        judges every plausible frame with against :meth:`predicted_points_mm`."""
        self.design = design
        self.frame_check = frame_check
        self.schedule = [(float(s), np.asarray(B, dtype=float)) for s, B in schedule]
        self.max_field_T = np.broadcast_to(np.asarray(max_field_T, dtype=float), (3,)).copy()
        self.allowed = allowed or (lambda B: True)
        self.S = segments_per_link
        self.spacing = spacing_m
        # The measurement noise the filter assumes: the tracker's, plus a floor for what
        # the four-parameter model cannot explain (misalignment, unmodelled physics).
        self.sigma = float(np.hypot(noise_m, 0.1e-3))
        self.max_step_T = float(max_step_T)
        self.damping = float(damping)
        self.horizon = int(horizon)
        self.resync_factor = float(resync_factor)
        # Stability margin: the smallest Hessian eigenvalue (in units of the mean bending
        # joint stiffness of the design links, as in the replay) is kept above ``margin``
        # where the schedule runs closer to a fold; a shortfall of 0.1 costs as much as
        # 0.1 * margin_weight_m / 1 m of error at every measured point.
        self.margin = float(margin)
        self.margin_weight = float(margin_weight_m)
        self.twin = FreeChain(design, self.S)
        self.R0 = np.asarray(design.base_rotation, dtype=float)
        # theta = (d_x, d_y, d_z [T], s); with the base pose (self.pose, its error state
        # (do, dw) reset to zero after every update) the filter's state has 10 entries;
        # information form of its Gaussian estimate
        self.theta = np.array([0.0, 0.0, 0.0, 1.0])
        self.pose = BasePose()
        self.info = np.diag(1.0 / np.array([offset_prior_T] * 3 + [scale_prior] + [base_offset_prior_m] * 3
                                           + [base_rotation_prior_rad] * 3) ** 2)
        # Process noise per row: lets the estimate follow slow changes (a misaligned
        # coil makes an "offset" that moves with the field); the base pose is constant.
        self.process = np.diag(np.array([0.03e-3] * 3 + [0.003] + [1e-7] * 3 + [1e-6] * 3) ** 2)
        self.q = np.zeros((0, 3))  # the twin's joint angles at the current insertion
        self.insertion = 0.0
        self.B_sent = np.zeros(3)
        self.correction = np.zeros(3)
        self.reference = self._reference()
        self.last_eig = float("nan")
        self._pending = None
        # re-planning from the estimated base pose (mcr_opt.rig.replan): the path's
        # targets in the nominal base frame, the planned correction of every row
        if replan_mode not in ("thread", "sync", "off"):
            raise ValueError(f"replan_mode must be thread, sync or off, got {replan_mode!r}")
        self.replan_mode = replan_mode if path_points_m is not None else "off"
        self.pose_first_m = float(design.link_length_m if pose_first_m is None else pose_first_m)
        self.replan_every = int(replan_every_rows)
        self.replan_sigma = (float(replan_sigma_m), float(replan_sigma_rad))
        self.planned = np.zeros((len(self.schedule), 3))
        self.plans: list = []  # (row adopted, Plan)
        self._plan_job = None  # (thread, result holder) of a plan being made
        self._last_plan_row = None
        if path_points_m is not None:
            path = (np.asarray(path_points_m, dtype=float) - design.base_origin_m) @ self.R0  # nominal frame
            self.targets = path_targets(path, design.link_length_m, [s for s, _ in self.schedule])

    # ------------------------------------------------------------------ reference
    def _reference(self) -> list[np.ndarray]:
        """The design's nominal shape after every row (base frame, at the tracker's arcs):
        what the schedule achieves on the model, i.e. the path as closely as the design
        follows it."""
        plant = Replayer(self.design, self.S)
        out = []
        for s, B in self.schedule:
            frame = plant.row(s, B)
            base = (frame.points_m - self.design.base_origin_m) @ self.R0
            out.append(resample_arcs(base, self.spacing, frame.insertion_m))
        return out

    # ------------------------------------------------------------------ model pieces
    def _B_eff_base(self, B_world, theta=None) -> np.ndarray:
        """The field the twin feels, in its own (estimated) base frame."""
        th = self.theta if theta is None else theta
        return self.pose.field_in_base(self.R0.T @ (th[3] * np.asarray(B_world) + th[:3]))

    def _settle(self, q, insertion, B_world, theta=None):
        n, f = self.twin.layout(insertion)
        q = self.twin.grow(q, n)
        if n == 0:
            return q, np.zeros((0, 0))
        k, m, _ = self.twin.arrays(n, f)
        q, H, _ = equilibrium(q, k, m, self._B_eff_base(B_world, theta), self.twin.k_bar, max_iter=30)
        return q, H

    def _advance(self, q, insertion_from, insertion_to, B_world):
        """The rig's order within a row: the new field at the old insertion, then the advance."""
        q, _ = self._settle(q, insertion_from, B_world)
        return self._settle(q, insertion_to, B_world)

    def _points(self, q, insertion):
        """(W, the twin's arc points as the tracker sees them: nominal frame)."""
        n, f = self.twin.layout(insertion)
        _, _, lengths = self.twin.arrays(n, f)
        W = arc_weights(lengths, self.spacing)
        return W, self.pose.to_nominal(W @ model.chain_points(q, lengths)) if n else np.zeros((0, 3))

    def _sensitivities(self, q, insertion, B_world, with_dq=False, with_pose=False):
        """Predicted arc points (nominal frame), d(points)/dq (3n_pts, 3n) and
        d(points)/dB_eff_world; with ``with_dq`` also (dq/dB_eff_world, the Hessian, the
        chain arrays), with ``with_pose`` also d(points)/d(do, dw) (3n_pts, 6) of the base
        pose's error state: the rigid move and the turned field the chain then feels."""
        n, f = self.twin.layout(insertion)
        k, m, lengths = self.twin.arrays(n, f)
        B_base = self._B_eff_base(B_world)
        H, _, dg_dB, dP = model.equilibrium_sensitivities(q, k, m, B_base, lengths)
        W = arc_weights(lengths, self.spacing)
        pts_base = W @ model.chain_points(q, lengths)
        R = self.pose.rotation
        dPq = np.einsum("ab,ibj->iaj", R, np.einsum("ip,pkj->ikj", W, dP)).reshape(-1, 3 * n)  # (3 n_pts, 3n)
        to_base = self.pose.rotation.T @ self.R0.T  # world tesla -> the twin's base frame
        rhs = np.column_stack([dg_dB @ to_base, dg_dB @ self.pose.field_jacobian(B_base)])
        try:
            dq = -np.linalg.solve(H, rhs)
        except np.linalg.LinAlgError:
            dq = -np.linalg.lstsq(H, rhs, rcond=None)[0]
        dq_dB = dq[:, :3]  # (3n, 3) per world tesla
        out = [self.pose.to_nominal(pts_base), dPq, dPq @ dq_dB]
        if with_dq:
            out.append((dq_dB, H, k, m))
        if with_pose:
            out.append(self.pose.rigid_jacobian(pts_base) + np.column_stack([np.zeros((3 * len(pts_base), 3)),
                                                                             dPq @ dq[:, 3:]]))
        return tuple(out)

    def _stability_rows(self, q, B_world, extra, s_hat):
        """Hinge residual and its Jacobian (per tesla of *sent* field) keeping the
        smallest eigenvalue above the margin; empty when it already is. The derivative is
        a finite difference along each field axis, with q moved to first order
        (dq/dB) - the exact third derivatives are not worth their cost here."""
        dq_dB, H, k, m = extra
        lam = float(np.linalg.eigvalsh(H)[0]) / self.twin.k_bar
        if lam >= self.margin:
            return None, None, lam
        h = 0.2e-3  # T: well inside the linear range of the equilibrium
        grad = np.zeros(3)
        for a in range(3):
            dB = np.zeros(3)
            dB[a] = h
            qa = q + (dq_dB @ dB).reshape(-1, 3)
            _, _, Ha = model.energy_derivatives(qa, k, m, self._B_eff_base(B_world + dB))
            grad[a] = (float(np.linalg.eigvalsh(Ha)[0]) / self.twin.k_bar - lam) / h
        return np.array([self.margin_weight * (self.margin - lam)]), (-self.margin_weight * grad * s_hat)[None, :], lam

    # ------------------------------------------------------------------ one row
    def step(self, r: int, measured_mm) -> Correction:
        """Row r: the tracker's points (base frame, mm) measured before the row's field,
        already found plausible (:class:`mcr_opt.rig.plausibility.FramePlausibility`).

        Raises :class:`NonFinite` (a FloatingPointError) when any stage of the arithmetic
        (innovation, estimate, state fit, prediction, correction) is not finite, and
        :class:`NoSafeField` when no field is within both the coil limits and the row
        limit; on any exception the estimator's state is as before the call, so that the
        caller can send :meth:`fallback` instead."""
        saved = (self.theta.copy(), self.info.copy(), self.q.copy(), self.last_eig, self.pose.copy())
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # checked below
                return self._step(r, measured_mm)
        except BaseException:
            self.theta, self.info, self.q, self.last_eig, self.pose = saved
            self._pending = None
            raise

    def predicted_points_mm(self) -> np.ndarray | None:
        """The shape the twin predicts now (after the field sent last, at the insertion
        made), every 1 mm of arc, nominal base frame [mm]; None before the robot is out."""
        if not len(self.q):
            return None
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            _, pts = self._points(self.q, self.insertion)
        return pts / MM if np.all(np.isfinite(pts)) else None

    def fallback(self, r: int) -> Correction:
        """Row r without a measurement (a missing or implausible reading, a correction
        that was late or refused): the correction sent last moves toward zero (the
        schedule) by at most ``max_step_T`` per axis, within the coil limits; so a
        fallback ramps back over several rows instead of snapping."""
        t0 = time.perf_counter()
        _, B_sched = self.schedule[r]
        limited: list = []
        B = self._within_limits(B_sched, np.zeros(3), limited)
        self._pending = None
        return Correction(B, B_sched.copy(), None, None, False, self.theta[:3].copy(), float(self.theta[3]), None,
                          sorted(set(limited)), time.perf_counter() - t0, self.pose_log())

    def pose_log(self) -> dict:
        """The base pose estimate and its standard deviations, for the row's log."""
        try:
            cov = np.linalg.inv(self.info)[4:, 4:]
        except np.linalg.LinAlgError:
            cov = None
        return self.pose.to_log(cov)

    # ------------------------------------------------------------------ one row
    def _step(self, r: int, measured_mm) -> Correction:
        t0 = time.perf_counter()
        s_prev = self.insertion
        s_r, B_sched = self.schedule[r]
        y = np.asarray(measured_mm, dtype=float).reshape(-1, 3) * MM
        twin_err = fit_err = 0.0
        resynced = False
        if len(self.q):
            pts, dPq, dPdB, dPpose = self._sensitivities(self.q, s_prev, self.B_sent, with_pose=True)
            n = min(len(y), len(pts))
            if n:
                e = (y[:n] - pts[:n]).reshape(-1)
                twin_err = float(np.sqrt(np.mean(np.sum((y[:n] - pts[:n]) ** 2, axis=1)))) / MM
                # theta update: points depend on theta through B_eff = s B_sent + d, and on
                # the base pose directly (where the chain starts) and through the field
                # its turned frame feels
                J = np.column_stack([dPdB[:3 * n] @ np.column_stack([np.eye(3), self.B_sent]), dPpose[:3 * n]])
                if s_prev < self.pose_first_m:
                    # the first emerged millimetres fix the base pose: the field's offset
                    # and gain barely act on so short a robot, and would only trade off
                    # against the pose, so they wait (their columns held at zero)
                    J[:, :4] = 0.0
                # a robust weight: a shape the twin cannot explain (another branch) must
                # not throw the constant-error estimate around; it re-seats the twin instead
                w = 1.0 if twin_err * MM <= self.resync_factor * self.sigma else \
                    (self.resync_factor * self.sigma / (twin_err * MM)) ** 2
                # forget a little each row (process noise), so that a slowly varying
                # error stays trackable; then add this row's information
                info = np.linalg.inv(np.linalg.inv(self.info) + self.process)
                info_new = info + w * (J.T @ J) / self.sigma**2
                dtheta = np.linalg.solve(info_new, w * (J.T @ e) / self.sigma**2)
                dtheta[:3] = np.clip(dtheta[:3], -0.3e-3, 0.3e-3)
                dtheta[3] = float(np.clip(dtheta[3], -0.03, 0.03))
                dtheta[4:7] = np.clip(dtheta[4:7], -1e-3, 1e-3)
                dtheta[7:] = np.clip(dtheta[7:], -0.05, 0.05)
                _require_finite("the disturbance estimate", dtheta, info_new, twin_err)
                self.theta = self.theta + dtheta[:4]
                self.theta[3] = float(np.clip(self.theta[3], 0.5, 1.5))
                self.pose.update(dtheta[4:7], dtheta[7:])
                _require_finite("the base pose estimate", self.pose.offset_m, self.pose.rotation)
                self.info = info_new
                # the twin at the new estimate: Newton from its current state
                q_new, _ = self._settle(self.q, s_prev, self.B_sent)
                _, pts_new = self._points(q_new, s_prev)
                res = y[:n] - pts_new[:n]
                fit_err = float(np.sqrt(np.mean(np.sum(res**2, axis=1)))) / MM
                if fit_err * MM > self.resync_factor * self.sigma:
                    q_fit = self._fit_state(q_new, s_prev, y[:n])
                    q_new, _ = self._settle(q_fit, s_prev, self.B_sent)
                    _, pts_new = self._points(q_new, s_prev)
                    res = y[:n] - pts_new[:n]
                    fit_err = float(np.sqrt(np.mean(np.sum(res**2, axis=1)))) / MM
                    resynced = True
                _require_finite("the state estimate", q_new, fit_err)
                self.q = q_new
        # feed-forward: the field whose effect on the robot is the scheduled one
        s_hat, d_hat = self.theta[3], self.theta[:3]
        plan_log = self._plan(r, s_prev)
        B_ff = (B_sched - d_hat) / s_hat + self.planned[r]
        q_pred, _ = self._advance(self.q, s_prev, s_r, B_ff)
        limited = []
        pred_err = 0.0
        dB = np.zeros(3)
        if len(q_pred) and r < len(self.reference):
            pts, _, dPdB, extra = self._sensitivities(q_pred, s_r, B_ff, with_dq=True)
            # targets: this row's reference, and (weighted down) the next rows', whose
            # shapes this row's field moves as well (the robot keeps it until the next row)
            res, jac = [], []
            for j in range(self.horizon):
                if r + j >= len(self.reference):
                    break
                ref = self.reference[r + j]
                n = min(len(ref), len(pts))
                wj = 0.5**j
                res.append(wj * (pts[:n] - ref[:n]).reshape(-1))
                jac.append(wj * dPdB[:3 * n] * s_hat)
            n_pts = max(1, sum(len(x) for x in res) // 3)
            hinge, hinge_jac, self.last_eig = self._stability_rows(q_pred, B_ff, extra, s_hat)
            if hinge is not None:
                res.append(hinge * np.sqrt(n_pts))
                jac.append(hinge_jac * np.sqrt(n_pts))
                limited.append("margin")
            e = np.concatenate(res)
            J = np.vstack(jac)
            pred_err = float(np.sqrt(np.mean(res[0].reshape(-1, 3) ** 2 * 3))) / MM if len(res[0]) else 0.0
            JtJ = J.T @ J
            mu = self.damping * (np.trace(JtJ) / 3 + 1e-12)
            dB = -np.linalg.solve(JtJ + mu * np.eye(3), J.T @ e)
        target_corr = B_ff - B_sched + dB
        _require_finite("the predicted shape and correction", B_ff, q_pred, dB, pred_err, target_corr)
        B = self._within_limits(B_sched, target_corr, limited)
        limited = sorted(set(limited))
        out = Correction(B, B_sched.copy(), fit_err, twin_err, resynced, d_hat.copy(), float(s_hat), pred_err,
                         limited, base_pose={**self.pose_log(), "planned_correction_T": self.planned[r].tolist(),
                                             **plan_log})
        self._pending = (r, B.copy(), B_ff, q_pred)
        out.compute_s = time.perf_counter() - t0
        return out

    # ------------------------------------------------------------------ re-planning
    def _pose_known(self) -> bool:
        """The base pose is estimated well enough to plan from, and is off the nominal one."""
        try:
            sd = np.sqrt(np.clip(np.diag(np.linalg.inv(self.info))[4:], 0.0, None))
        except np.linalg.LinAlgError:
            return False
        if not (np.all(sd[:3] <= self.replan_sigma[0]) and np.all(sd[3:5] <= self.replan_sigma[1])):
            return False
        # known, and not where the design put it: otherwise the design's schedule stands
        off = np.abs(self.pose.offset_m) > np.maximum(3 * sd[:3], self.replan_sigma[0])
        turned = np.abs(self.pose.angles_rad[:2]) > np.maximum(3 * sd[3:5], self.replan_sigma[1])
        return bool(np.any(off) or np.any(turned))

    def _plan(self, r: int, s_prev: float) -> dict:
        """Adopt a finished plan; start a new one from row r when the base pose is known
        and the last plan is ``replan_every`` rows old. Returns what to log."""
        log = self._collect(r)
        if (self.replan_mode == "off" or self._plan_job is not None or r >= len(self.schedule) - 2
                or not len(self.q) or not self._pose_known()
                or (self._last_plan_row is not None and r - self._last_plan_row < self.replan_every)):
            return log
        self._last_plan_row = r
        rows = [s for s, _ in self.schedule[r:]]
        B_ff = np.array([(B - self.theta[:3]) / self.theta[3] for _, B in self.schedule[r:]])
        args = (PlanTwin(self.twin, self.R0, self.pose, self.theta, self.spacing), self.q.copy(), s_prev, r, rows,
                B_ff, self.targets[r:])
        kw = dict(link_length=self.design.link_length_m, max_field_T=self.max_field_T, margin=self.margin)
        holder: dict = {}

        def work():
            try:
                with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                    plan = replan(*args, **kw)
                if plan is not None:
                    _require_finite("the re-plan", plan.corrections_T, *plan.predicted)
                holder["plan"] = plan
            except Exception as exc:  # noqa: BLE001  a failed plan is logged and dropped, never raised
                holder["error"] = f"{type(exc).__name__}: {exc}"

        if self.replan_mode == "sync":
            work()
            self._plan_job = (None, holder)
            return {**log, **self._collect(r)}
        thread = threading.Thread(target=work, name="mcr-opt replan", daemon=True)
        self._plan_job = (thread, holder)
        thread.start()
        return log

    def _collect(self, r: int) -> dict:
        """A plan that is ready: adopted from row r on if it improves on the schedule."""
        job = self._plan_job
        if job is None or (job[0] is not None and job[0].is_alive()):
            return {}
        self._plan_job = None
        plan = job[1].get("plan")
        if "error" in job[1]:
            return {"replan_error": job[1]["error"]}
        if plan is None or not plan.cost_after_mm < plan.cost_before_mm:
            return {}
        self._adopt(plan, r)
        return {**plan.to_log(), "replan_adopted_at_row": r}

    def _adopt(self, plan, r: int) -> None:
        """Rows r.. of ``plan`` become the planned corrections and the reference."""
        for j in range(max(r, plan.first_row), len(self.schedule)):
            self.planned[j] = plan.corrections_T[j - plan.first_row]
            self.reference[j] = plan.predicted[j - plan.first_row]
        self.plans.append((r, plan))

    def _within_limits(self, B_sched, target_corr, limited) -> np.ndarray:
        """The field to send: ``B_sched`` plus the correction nearest ``target_corr`` that
        keeps every limit. The correction moves from the one sent last by at most
        ``max_step_T`` per axis on every path (the row limit), each field component stays
        within max_field_T, and the currents must pass ``allowed``. When the current check
        binds, the correction goes as far toward the target as it allows along the line
        from the last correction (or, if that is no longer allowed under this row's
        schedule, from one row-limit step toward the schedule): the feasible set is convex,
        so the search is a bisection. Raises :class:`NoSafeField` if neither is allowed."""
        prev, step = self.correction, self.max_step_T
        corr = prev + np.clip(target_corr - prev, -step, step)
        if np.any(np.abs(target_corr - prev) > step):
            limited.append("step")
        clipped = np.clip(B_sched + corr, -self.max_field_T, self.max_field_T) - B_sched
        if np.any(clipped != corr):
            limited.append("field")
            corr = np.clip(clipped, prev - step, prev + step)
        if self.allowed(self._field(B_sched, corr)):
            return self._field(B_sched, corr)
        limited.append("current")
        for anchor in (prev, prev - np.clip(prev, -step, step)):
            if not self.allowed(self._field(B_sched, anchor)):
                continue
            lo, hi = 0.0, 1.0  # the allowed part of anchor -> corr is [0, t*]
            for _ in range(20):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if self.allowed(self._field(B_sched, anchor + mid * (corr - anchor))) else (lo, mid)
            return self._field(B_sched, anchor + lo * (corr - anchor))
        raise NoSafeField(f"no field within the coil limits is within {step * 1e3:g} mT per axis of the "
                          f"last correction {np.round(prev * 1e3, 3).tolist()} mT")

    def _field(self, B_sched, corr) -> np.ndarray:
        return np.clip(B_sched + corr, -self.max_field_T, self.max_field_T)

    def _fit_state(self, q0, insertion, y, iterations: int = 3):
        """Joint angles that best fit the points (Gauss-Newton, Levenberg damping, a weak
        pull to q0 so that unobserved directions, e.g. twist, stay put)."""
        q = q0.copy()
        y = self.pose.to_base(y)  # the chain's own frame, from where it really starts
        n, f = self.twin.layout(insertion)
        k, m, lengths = self.twin.arrays(n, f)
        W = arc_weights(lengths, self.spacing)[:len(y)]
        lam = 1e-4  # m^2 per rad^2: a 1 cm pull per rad, far weaker than the data
        for _ in range(iterations):
            _, _, _, dP = model.equilibrium_sensitivities(q, k, m, np.zeros(3), lengths)
            J = np.einsum("ip,pkj->ikj", W, dP).reshape(-1, 3 * n)
            e = (y - W @ model.chain_points(q, lengths)).reshape(-1)
            A = J.T @ J + lam * np.eye(3 * n)
            dq = np.linalg.solve(A, J.T @ e - lam * (q - q0).reshape(-1))
            q = q + dq.reshape(-1, 3)
        return q

    def sent(self, r: int, field_T) -> None:
        """The field that went out for row r (the proposal, or the schedule's when the
        correction was late or refused): the twin follows the rig's order with it."""
        B = np.asarray(field_T, dtype=float)
        s_r = self.schedule[r][0]
        if self._pending is not None and self._pending[0] == r and np.array_equal(self._pending[1], B):
            _, _, B_ff, q_pred = self._pending
            if np.array_equal(B, B_ff):
                q = q_pred
            else:  # a small change of field from the predicted state: Newton from there
                q, _ = self._settle(q_pred, s_r, B)
        else:
            q, _ = self._advance(self.q, self.insertion, s_r, B)
        self.q, self.insertion, self.B_sent = q, s_r, B.copy()
        self.correction = B - self.schedule[r][1]
        self._pending = None

