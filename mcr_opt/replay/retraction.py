"""Retraction: the way out from the end of an insertion, on the replay's own robot
(docs/replay.md, "Retraction").

A retraction row is a schedule row like an insertion row, in the rig's order: the coils
first take the row's field, then the base withdraws to the row's ``insertion_m``; the
withdrawn segments re-enter the straight, clamped sleeve one at a time
(:meth:`~mcr_opt.replay.chain.Replayer.withdraw`). The retraction is replayed on the
same :class:`~mcr_opt.replay.chain.Replayer` that has just run the insertion, so it
starts from the insertion's last equilibrium and every per-frame quantity of the
insertion replay is computed for it the same way.

Two schedules: the one ``solve --retract`` designed (solution ``retraction``,
:mod:`mcr_opt.design.retraction`), or the insertion run backwards
(:func:`reversed_schedule`): for insertion rows (s_r, B_r), r = R..1, the row
(s_(r-1), B_r). Under the field-first order this is the exact time reversal: the
robot withdraws under the field it advanced under, and the next row then sets the field
of the row before, so every state of the insertion is passed through again, backwards.

This module imports numpy and the package's light modules only (``simulate`` stays
CasADi-free).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import polyline_point
from ..rig_conditions import RigCondition
from .chain import ChainDesign, ReplayResult, Replayer, run_rows

REVERSED, DESIGNED = "reversed", "designed"


def reversed_schedule(schedule, start_inserted_m: float = 0.0) -> list[tuple[float, np.ndarray]]:
    """The insertion ``schedule`` run backwards, as field-first retraction rows: for
    r = R..1, (insertion of row r-1, field of row r); row 0 is ``start_inserted_m``."""
    rows = [(float(s), np.asarray(B, dtype=float)) for s, B in schedule]
    before = [start_inserted_m] + [s for s, _ in rows[:-1]]
    return [(before[r], rows[r][1].copy()) for r in range(len(rows) - 1, -1, -1)]


def frame_path_error_mm(frame, link_length_m: float, S: int, path_points_m) -> float | None:
    """Follow-the-leader error of one frame [mm]: the mean distance of the robot's points
    at the tip and every link length back from it (free segment ends n, n-S, ...) to the
    path at the same arc length (the polyline through the path's link points). At a
    whole-link insertion t these are the link ends 1..t, and the value is that design
    step's Fig. 8 error. None when nothing is out."""
    n = len(frame.joint_angles_rad)
    if n == 0:
        return None
    path = np.asarray(path_points_m, dtype=float)
    idx = np.arange(n, 0, -S)
    arcs = frame.insertion_m - link_length_m * np.arange(len(idx))
    target = np.array([polyline_point(path, link_length_m, float(a)) for a in arcs])
    return 1e3 * float(np.mean(np.linalg.norm(frame.points_m[idx] - target, axis=1)))


def path_error_summary(result: ReplayResult, link_length_m: float, path_points_m) -> tuple[list, dict]:
    """(per-frame follow-the-leader errors, {mean, max} over the frames with something out)."""
    if path_points_m is None:
        return [None] * len(result.frames), {"mean_path_error_mm": None, "max_path_error_mm": None}
    errs = [frame_path_error_mm(f, link_length_m, result.segments_per_link, path_points_m) for f in result.frames]
    out = [e for e in errs if e is not None]
    return errs, {"mean_path_error_mm": float(np.mean(out)) if out else None,
                  "max_path_error_mm": float(np.max(out)) if out else None}


def min_hessian_eig(result: ReplayResult) -> float | None:
    vals = [f.min_hessian_eig for f in result.frames if len(f.joint_angles_rad)]
    return float(min(vals)) if vals else None


@dataclass
class Retraction:
    """An insertion replay and the retraction replayed after it on the same robot."""

    source: str  # DESIGNED or REVERSED
    insertion: ReplayResult
    result: ReplayResult  # the retraction's frames and metrics
    link_length_m: float
    path_points_m: np.ndarray | None

    def metrics(self, which: ReplayResult | None = None) -> dict:
        """The insertion replay's metrics (of the retraction, or of ``which``), plus the
        follow-the-leader error over every frame and the smallest eigenvalue."""
        rep = which or self.result
        _, summary = path_error_summary(rep, self.link_length_m, self.path_points_m)
        return {**rep.metrics(), **summary, "min_hessian_eig": min_hessian_eig(rep)}

    def to_json(self) -> dict:
        """SIM.json of the retraction (docs/file-formats.md): the insertion replay's format,
        its frames the retraction's, with ``retraction`` keys added."""
        doc = self.result.to_json()
        errs, _ = path_error_summary(self.result, self.link_length_m, self.path_points_m)
        for frame, e in zip(doc["frames"], errs):
            frame["path_error_mm"] = e
        doc["retraction"] = True
        doc["retraction_schedule"] = self.source
        doc["metrics"] = self.metrics()
        doc["insertion_metrics"] = self.metrics(self.insertion)
        return doc


def retract(design: ChainDesign, schedule, retraction_rows, segments_per_link: int = 10, path_points_m=None,
            perturbation_rad: float = 0.0, condition: RigCondition | None = None,
            source: str = DESIGNED, contact=None) -> Retraction:
    """Replay the insertion ``schedule``, then ``retraction_rows`` (field-first withdraw
    rows, :func:`reversed_schedule` or a designed one) on the same robot. The arguments
    are those of :func:`~mcr_opt.replay.chain.replay` (``contact``: the lumen, whose
    clearance and wall force every frame of both then reports)."""
    robot = Replayer(design, segments_per_link, 0.0, perturbation_rad, condition, contact)
    insertion = run_rows(robot, schedule, path_points_m)
    result = run_rows(robot, retraction_rows, path_points_m, withdraw=True)
    return Retraction(source, insertion, result, design.link_length_m,
                      None if path_points_m is None else np.asarray(path_points_m, dtype=float))
