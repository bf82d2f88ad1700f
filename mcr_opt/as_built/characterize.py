"""A schedule that makes the robot as built identifiable (``mcr-opt characterize``,
docs/as_built.md, "Characterization").

The design's own insertion, with probes added: at each whole-link depth the insertion
stops, the field ramps (within the row limit) from the schedule's to a probe field, holds
for a measured row, and ramps back before the insertion goes on. The probes are chosen
greedily for D-optimality: each next probe is the candidate that most increases the log
determinant of the Fisher information of the identification's parameters (the observed
design itself, the prior, and the probes chosen so far), among candidates that stay within
every limit: the field per axis, the change per row, stability (every row's smallest
Hessian eigenvalue above the margin), the lumen (no point of the robot's surface beyond its
wall) and the way back (the robot returns to the branch it left).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..replay.chain import replay
from .identify import Priors
from .observations import Observation, Run
from .robot_model import AsBuiltModel

PROBE_MT = (5.0, 10.0)  # probe sizes: a change of this much along one world axis
STABILITY_MARGIN = 0.1  # smallest Hessian eigenvalue / k_bar along every probe row
RETURN_TOLERANCE_MM = 0.05  # the robot back where it was once the field is back


@dataclass(frozen=True)
class Characterization:
    schedule: list  # [(insertion_m, field_T)]
    probes: list  # [{"depth_mm", "field_change_mT", "rows"}]
    sigma_design: np.ndarray  # per parameter, observing the design's own schedule
    sigma_characterized: np.ndarray
    log_det_gain: float  # log det(I_char) - log det(I_design)


def _ramp(B_from, B_to, max_change_T: float) -> list:
    """The fields of a ramp from B_from to B_to (excluded), then B_to, each row's change
    within max_change_T per component."""
    delta = np.asarray(B_to) - np.asarray(B_from)
    k = max(1, int(math.ceil(np.max(np.abs(delta)) / max_change_T - 1e-9)))
    return [np.asarray(B_from) + delta * (j / k) for j in range(1, k + 1)]


def _information(J: np.ndarray, noise_mm: float) -> np.ndarray:
    J = J.reshape(-1, J.shape[-1]) / noise_mm
    return J.T @ J


def characterize(sol, design, *, max_field_T: float, max_change_T: float, noise_mm: float = 0.2,
                 priors: Priors = Priors(), probes_per_depth: int = 2, lumen=None) -> Characterization:
    """The characterization schedule of solution ``sol`` (its robot ``design``)."""
    rows = [(float(s), np.asarray(B, dtype=float)) for s, B in sol.schedule]
    link = design.link_length_m
    model = AsBuiltModel(design)
    prior = np.diag(1.0 / priors.sigmas(model.n_links) ** 2)
    base_info = prior + _information(_all_frames_jacobian(model, rows), noise_mm)
    tube = None if lumen is None or sol.path_points_m is None else lumen.tube(sol.path_points_m)
    radius = None if sol.diameter_m is None else sol.diameter_m / 2
    depths = [r for r, (s, _) in enumerate(rows) if abs(s / link - round(s / link)) < 1e-9 and s > 0]
    candidates = []
    for r in depths:
        s, B = rows[r]
        for size in PROBE_MT:
            for axis in range(3):
                for sign in (1.0, -1.0):
                    target = B.copy()
                    target[axis] += sign * size * 1e-3
                    if np.max(np.abs(target)) > max_field_T:
                        continue
                    up = _ramp(B, target, max_change_T)
                    down = _ramp(target, B, max_change_T)
                    probe_rows = [(s, f) for f in up] + [(s, target)] + [(s, f) for f in down]
                    J = _probe_jacobian(model, rows[:r + 1], probe_rows, design, tube, radius)
                    if J is not None:
                        candidates.append({"row": r, "rows": probe_rows, "info": _information(J, noise_mm),
                                           "depth_mm": s * 1e3, "field_change_mT": (target - B) * 1e3})
    chosen, info = [], base_info.copy()
    for _ in range(probes_per_depth * len(depths)):
        best, gain = None, 0.0
        _, logdet = np.linalg.slogdet(info)
        for c in candidates:
            if any(c is x for x in chosen) or sum(x["row"] == c["row"] for x in chosen) >= probes_per_depth:
                continue
            g = np.linalg.slogdet(info + c["info"])[1] - logdet
            if g > gain + 1e-9:
                best, gain = c, g
        if best is None:
            break
        chosen.append(best)
        info = info + best["info"]
    schedule = []
    for r, row in enumerate(rows):
        schedule.append(row)
        for c in chosen:
            if c["row"] == r:
                schedule += c["rows"]
    sigma_design = np.sqrt(np.diag(np.linalg.inv(base_info)))
    char_info = prior + _information(_all_frames_jacobian(model, schedule), noise_mm)
    sigma_char = np.sqrt(np.diag(np.linalg.inv(char_info)))
    gain = float(np.linalg.slogdet(char_info)[1] - np.linalg.slogdet(base_info)[1])
    probes = [{"depth_mm": round(c["depth_mm"], 6), "field_change_mT": np.round(c["field_change_mT"], 6).tolist(),
               "rows": len(c["rows"])} for c in sorted(chosen, key=lambda c: c["row"])]
    return Characterization(schedule, probes, sigma_design, sigma_char, gain)


def _run_of(rows, observe_rows=None) -> Run:
    """A run of ``rows`` observed after every row (or after those in ``observe_rows``)."""
    obs = []
    for r, (s, _) in enumerate(rows, start=1):
        n = int(math.floor(s * 1e3 + 1e-6))
        if n and (observe_rows is None or r in observe_rows):
            obs.append(Observation(r, s, np.zeros((n, 3)), f"row {r}"))
    return Run("characterization", tuple(rows), tuple(obs), (), {})


def _all_frames_jacobian(model, rows) -> np.ndarray:
    pred = model.predict(np.zeros(model.n_params), _run_of(rows))
    return np.concatenate([j.reshape(-1, model.n_params) for j in pred.jacobians])


def _probe_jacobian(model, prefix, probe_rows, design, tube, radius):
    """The Jacobian of every frame an observe run takes of a probe after ``prefix`` (its
    ramps, its hold), or None when the probe breaks a limit (stability, the lumen, the way
    back)."""
    rows = list(prefix) + list(probe_rows)
    result = replay(design, rows, model.S, None)
    frames = result.frames
    for f in frames[len(prefix):]:
        if not f.stable or f.min_hessian_eig < STABILITY_MARGIN:
            return None
        if tube is not None and radius is not None:
            pr = tube.project(f.points_m[1:])
            if np.any(pr.distance + radius > pr.radius):
                return None
    before, after = frames[len(prefix) - 1].points_m, frames[-1].points_m
    if np.max(np.linalg.norm(after - before, axis=1)) * 1e3 > RETURN_TOLERANCE_MM:
        return None
    # an observe run sees the robot after every row of the probe (the ramps too)
    seen = set(range(len(prefix) + 1, len(rows) + 1))
    pred = model.predict(np.zeros(model.n_params), _run_of(rows, seen))
    return np.concatenate([j.reshape(-1, model.n_params) for j in pred.jacobians])
