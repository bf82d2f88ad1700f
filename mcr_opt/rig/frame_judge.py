"""Is a tracker frame this robot, where the closed loop predicts it? (docs/closed_loop.md,
"Frames judged against the robot")

:class:`~mcr_opt.rig.plausibility.FramePlausibility` checks a frame against geometry alone;
a frame can pass it and still be wrong: a frozen camera (the same frame again, or the
last one with a point added), a mirrored image, a body folded back on itself, a bend
the robot cannot make. :class:`RobotFrameCheck` judges each plausible frame of a
closed-loop run against the robot and the controller's predicted shape for that row
(its twin after the field sent last, at the insertion made), and names the kind of
refusal; :data:`POLICY` says what the run does with each kind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# What a closed-loop run does with a refused frame (docs/closed_loop.md states why):
# "stop" ends the run before the row goes out (coils to zero); "open loop" sends the row
# without a correction, and the missing-reading policy (readings.MissingReadings) ends
# the run after max_missing_in_row such rows in a row.
POLICY = {"frozen": "stop", "lagged": "stop", "mirrored": "stop", "fold-back": "stop", "curvature": "stop",
          "trust radius": "open loop"}
# A frame is lagged when it is the robot of an earlier row: it fits the prediction of one
# of the last LAG_ROWS rows better than this row's by more than LAG_SIGMAS standard
# deviations of what the tracker noise can do to that comparison. A frame one row late
# has the count of a length measured a hair short (k - 1 points at k mm), so the count
# cannot tell them apart; the shape can, once the two predictions differ. Two rows late
# or more, the count is wrong and FramePlausibility refuses it.
# One row's evidence is z = (|frame - this row's prediction|^2 - |frame - the earlier
# one's|^2) / (2 noise |the two predictions apart|): normal with mean +-apart / (2 noise)
# (a late frame +, a true one -) and unit variance. A row is tested only where the two
# predictions are LAG_SEPARATION noise sigmas apart or more (root sum over the points):
# where they nearly coincide neither the noise nor a model error smaller than half their
# distance can make a true frame look late. A lag is named on one tested row beyond
# LAG_SIGMAS, or when successive tested rows' evidence, each less LAG_DRIFT, sums beyond
# LAG_CUSUM (a CUSUM test; an untested row resets it). Measured on the pancreatic design's
# closed loop with 0.2 mm noise: a late tracker is named within 30 rows, a true frame one
# point short never (tests/rig/test_rig_frames.py).
LAG_ROWS = 2
LAG_SEPARATION = 2.0
LAG_SIGMAS = 5.0
LAG_DRIFT = 0.5
LAG_CUSUM = 6.0
# Chords this long (in points, 1 mm apart) measure the frame's bending: long enough that
# tracker noise barely turns them, short enough to see a fold.
BASELINE_POINTS = 5
# The body cannot pass through itself: two of its points at least SELF_GAP_POINTS mm of
# arc apart are farther apart than this (half the 2 mm body of the paper's robots; at 0.2
# mm of noise a true frame never comes near it: its radius of curvature is above 1 mm).
SELF_CONTACT_MM = 1.0
SELF_GAP_POINTS = 3
# Reflections through planes that hold the insertion axis, and the one across the
# insertion plane: what a mirrored camera image gives (x -> -x, y -> -y, z -> -z).
# A frame is mirrored when it fits the reflected prediction this much better than the
# prediction itself (a true frame never does: the reflection only adds distance, unless
# the prediction itself is the mirror image).
MIRROR_RATIO = 0.7
# ... over this many points at least: in fewer dimensions the tracker noise alone may
# point toward the reflection (a false refusal at 2 mm inserted, measured: seed 3 of
# benchmarks/closed_loop_refusals.py); over 10 points it is a 4-sigma coincidence.
MIRROR_MIN_POINTS = 10
_REFLECTIONS = {"x": np.diag([-1.0, 1.0, 1.0]), "y": np.diag([1.0, -1.0, 1.0]), "z": np.diag([1.0, 1.0, -1.0])}


@dataclass(frozen=True)
class Verdict:
    kind: str  # a key of POLICY
    reason: str

    @property
    def policy(self) -> str:
        return POLICY[self.kind]


def max_curvature_per_mm(design, max_field_T: float) -> float:
    """The largest curvature [1/mm] the robot can take in a uniform field of magnitude
    ``max_field_T``: at each joint the bending moment is at most the sum of the distal
    links' |m| B (a uniform field makes no force), and the chain bends by moment /
    (k L) per unit length (joint stiffness k, link length L; the replay's segments keep
    that ratio)."""
    m = np.linalg.norm(np.asarray(design.moments_body_Am2, dtype=float), axis=1)
    k = np.asarray(design.joint_stiffness, dtype=float)[:, :2].min(axis=1)  # the softer bending axis
    distal = np.cumsum(m[::-1])[::-1]  # sum over links j..n-1
    return float(np.max(distal * max_field_T / (k * design.link_length_m))) * 1e-3


class RobotFrameCheck:
    """The closed loop's judgement of one plausible frame (points every 1 mm of arc, mm,
    nominal base frame). Public API::

        check = RobotFrameCheck(max_curvature_per_mm, noise_mm=0.2, trust_radius_mm=5.0)
        verdict = check.judge(points_mm, predicted_mm)   # None: accepted; else Verdict(kind, reason)

    ``predicted_mm``: the controller's predicted shape at the frame's insertion (None
    before the robot is out: only the robot checks run). In order:

    1. **frozen**: the frame's points equal the last frame's (over the points they share,
       to 1e-9 mm: a frame repeated, or extended by a point) while the prediction moved
       by at least ``frozen_motion_mm`` between the two over those points;
       **lagged**: over the n points the frame has, it fits the prediction of one of the
       last LAG_ROWS rows (``row`` numbers them; it must have n points too) better than
       this row's, by the test the constants LAG_* describe: the frame is an earlier robot;
    2. **fold-back**: two points SELF_GAP_POINTS mm of arc apart or more are closer than
       SELF_CONTACT_MM (the body would pass through itself), or **fold-back** /
       **curvature**: the turn between two chords of BASELINE_POINTS mm exceeds what the
       strongest field can bend the robot over that arc (``max_curvature_per_mm`` x
       ``curvature_margin``) plus what the tracker noise can turn a chord (8 noise /
       baseline); such a turn beyond 90 degrees is named fold-back;
    3. **mirrored**: over MIRROR_MIN_POINTS points or more, farther than ``mirror_min_mm``
       (rms) from the prediction, and nearer than MIRROR_RATIO of that to the prediction
       reflected through a plane of the base frame;
    4. **trust radius**: a point farther than ``trust_radius_mm`` from the prediction.

    Frames shorter than the prediction by a point (a length measured a hair short: the
    count comes from the measured length rounded down) compare over the points they share.
    """

    def __init__(self, max_curvature_per_mm: float, noise_mm: float = 0.2, trust_radius_mm: float = 5.0,
                 frozen_motion_mm: float = 0.05, curvature_margin: float = 1.5, mirror_min_mm: float = 0.6):
        for name, value in (("max_curvature_per_mm", max_curvature_per_mm), ("noise_mm", noise_mm),
                            ("trust_radius_mm", trust_radius_mm), ("frozen_motion_mm", frozen_motion_mm),
                            ("curvature_margin", curvature_margin), ("mirror_min_mm", mirror_min_mm)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        self.max_turn_rad = min(math.pi, max_curvature_per_mm * curvature_margin * BASELINE_POINTS
                                + 8.0 * noise_mm / BASELINE_POINTS)
        self.trust_radius_mm = float(trust_radius_mm)
        self.frozen_motion_mm = float(frozen_motion_mm)
        self.mirror_min_mm = float(mirror_min_mm)
        self.noise_mm = max(float(noise_mm), 0.01)  # a noiseless tracker still rounds its output
        self._last: tuple[np.ndarray, np.ndarray | None] | None = None  # (frame, its prediction)
        self._earlier: list[tuple[int | None, np.ndarray]] = []  # (row, prediction), newest first
        self._lag_sum = 0.0  # the CUSUM of the lag evidence
        self.measures: dict = {}  # the last frame's numbers, for the row's log

    def judge(self, points_mm, predicted_mm=None, row: int | None = None) -> Verdict | None:
        pts = np.asarray(points_mm, dtype=float).reshape(-1, 3)
        pred = None if predicted_mm is None else np.asarray(predicted_mm, dtype=float).reshape(-1, 3)
        last, self._last = self._last, (pts.copy(), None if pred is None else pred.copy())
        earlier = self._earlier
        if pred is not None:
            self._earlier = [(row, pred.copy()), *earlier][:LAG_ROWS]
        self.measures = {}
        if last is not None:
            verdict = self._frozen(pts, pred, *last)
            if verdict:
                return verdict
        if pred is not None:
            verdict = self._lagged(pts, pred, earlier, row)
            if verdict:
                return verdict
        verdict = self._bend(pts)
        if verdict or pred is None:
            return verdict
        n = min(len(pts), len(pred))
        if n == 0:
            return None
        diff = pts[:n] - pred[:n]
        rms = float(np.sqrt(np.mean(np.sum(diff**2, axis=1))))
        if rms > self.mirror_min_mm and n >= MIRROR_MIN_POINTS:
            for plane, S in _REFLECTIONS.items():
                mirrored = float(np.sqrt(np.mean(np.sum((pts[:n] - pred[:n] @ S) ** 2, axis=1))))
                if mirrored < MIRROR_RATIO * rms:
                    return Verdict("mirrored", f"mirrored: {rms:.3g} mm rms from the predicted shape, {mirrored:.3g} mm "
                                               f"from it reflected ({plane} -> -{plane})")
        far = np.linalg.norm(diff, axis=1)
        i = int(np.argmax(far))
        self.measures["predicted_distance_mm"] = round(float(far[i]), 4)
        if far[i] > self.trust_radius_mm:
            return Verdict("trust radius", f"point {i + 1} is {far[i]:.3g} mm from the predicted shape "
                                           f"(trust_radius_mm {self.trust_radius_mm:g})")
        return None

    def _frozen(self, pts, pred, last_pts, last_pred) -> Verdict | None:
        n = min(len(pts), len(last_pts))
        if n == 0 or np.max(np.abs(pts[:n] - last_pts[:n])) > 1e-9:
            return None
        if pred is None or last_pred is None:
            return None
        m = min(n, len(pred), len(last_pred))
        # (a straight robot that advances keeps its points where they were: no motion)
        moved = float(np.max(np.linalg.norm(pred[:m] - last_pred[:m], axis=1))) if m else 0.0
        if moved < self.frozen_motion_mm:
            return None
        return Verdict("frozen", f"frozen: the frame repeats the last one's {n} points while the robot was predicted "
                                 f"to move {moved:.3g} mm (frozen_motion_mm {self.frozen_motion_mm:g})")

    def _lagged(self, pts, pred, earlier, row) -> Verdict | None:
        n = len(pts)
        tested = False
        verdict = None
        if n and len(pred) >= n:
            now = float(np.sum((pts - pred[:n]) ** 2))
            for back_index, (old_row, old) in enumerate(earlier):
                rows_back = (row - old_row) if row is not None and old_row is not None else None
                if rows_back is not None and not 1 <= rows_back <= LAG_ROWS:
                    continue  # rows in between had no judged frame: that prediction is not "the last row's"
                if len(old) < n:
                    continue
                apart = float(np.sqrt(np.sum((pred[:n] - old[:n]) ** 2)))
                if apart < LAG_SEPARATION * self.noise_mm:
                    continue
                then = float(np.sum((pts - old[:n]) ** 2))
                evidence = (now - then) / (2.0 * self.noise_mm * apart)
                how = None
                if evidence > LAG_SIGMAS:
                    how = f"by {evidence:.1f} noise sigmas in this row (at most {LAG_SIGMAS:g})"
                if back_index == 0:  # the last row's prediction carries the CUSUM
                    tested = True
                    self._lag_sum = max(0.0, self._lag_sum + evidence - LAG_DRIFT)
                    self.measures.update(lag_sigmas=round(evidence, 3), lag_cusum=round(self._lag_sum, 3))
                    if how is None and self._lag_sum > LAG_CUSUM:
                        how = (f"row after row: the evidence summed to {self._lag_sum:.1f} sigmas (CUSUM, "
                               f"at most {LAG_CUSUM:g})")
                if how:
                    back = f"{rows_back} row(s)" if rows_back is not None else "a row"
                    verdict = Verdict("lagged", f"lagged: the frame fits the robot predicted {back} ago "
                                                f"({math.sqrt(then / n):.3g} mm rms) better than this row's "
                                                f"({math.sqrt(now / n):.3g} mm rms) {how}: the tracker answers late")
                    break
        if not tested:
            self._lag_sum = 0.0
        return verdict

    def _bend(self, pts) -> Verdict | None:
        return self._self_contact(pts) or self._turn(pts)

    @staticmethod
    def _self_contact(pts) -> Verdict | None:
        g = SELF_GAP_POINTS
        if len(pts) <= g:
            return None
        d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=2)
        d[np.triu_indices(len(pts), -g + 1)] = np.inf  # pairs closer than g points in arc, and each pair once
        i, j = np.unravel_index(int(np.argmin(d)), d.shape)
        if d[i, j] >= SELF_CONTACT_MM:
            return None
        return Verdict("fold-back", f"fold-back: the body folds back on itself: points {j + 1} and {i + 1} "
                                    f"({i - j} mm of arc apart) are {d[i, j]:.3g} mm apart (at least "
                                    f"{SELF_CONTACT_MM:g} mm: it cannot pass through itself)")

    def _turn(self, pts) -> Verdict | None:
        b = BASELINE_POINTS
        if len(pts) < 2 * b + 1:
            return None
        u = pts[b:-b] - pts[:-2 * b]
        v = pts[2 * b:] - pts[b:-b]
        nu, nv = np.linalg.norm(u, axis=1), np.linalg.norm(v, axis=1)
        ok = (nu > 0) & (nv > 0)
        cos = np.ones(len(u))
        cos[ok] = np.sum(u[ok] * v[ok], axis=1) / (nu[ok] * nv[ok])
        turn = np.arccos(np.clip(cos, -1.0, 1.0))
        i = int(np.argmax(turn))
        self.measures["turn_deg"] = round(math.degrees(float(turn[i])), 3)
        if turn[i] <= self.max_turn_rad:
            return None
        kind = "fold-back" if turn[i] > math.pi / 2 else "curvature"
        what = "folds back on itself" if kind == "fold-back" else "bends more than the strongest field can make it"
        return Verdict(kind, f"{kind}: the body {what}: {math.degrees(turn[i]):.0f} deg over {2 * b} mm at point "
                             f"{i + b + 1} (at most {math.degrees(self.max_turn_rad):.0f} deg)")
