"""The Fig. 8 metric of a run, measured from its frames (docs/camera.md, "Measuring a run").

One frame per schedule row, taken after the row (as ``rig-sim --camera`` writes them and
as a camera recording at the rig's rate gives them): the last ``len(schedule)`` frames are
the rows'; frames before them (taken before the run) are skipped. At each design step t (the last row at t whole links inserted),
the tracked centerline gives the link ends at arcs l, 2l, ..., t*l from the insertion
point; the step's error is their mean distance to path points 1..t (the metric of
docs/conventions.md and of the replay), and the run's error the mean over the steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError


@dataclass
class StepMeasurement:
    step: int
    row: int
    frame: str
    insertion_m: float
    error_mm: float | None  # None when the frame was refused
    reason: str | None = None
    link_ends_mm: np.ndarray | None = None  # (t, 3) world frame
    curve_mm: np.ndarray | None = None  # the tracked centerline, world frame
    predicted_error_mm: float | None = None


@dataclass
class Measurement:
    steps: list[StepMeasurement] = field(default_factory=list)
    frames_read: int = 0
    frames_refused: int = 0
    tracked: list = field(default_factory=list)  # (frame index, (n, 3) base points)
    last_image: object = None  # the last design step's frame

    @property
    def mean_error_mm(self) -> float:
        vals = [s.error_mm for s in self.steps if s.error_mm is not None]
        return float(np.mean(vals)) if vals else float("nan")


def link_ends_base_mm(curve_mm, t: int, link_mm: float) -> np.ndarray | None:
    """Points at arcs link_mm * (1..t) of a centerline (base frame, from the origin); None
    when the curve is shorter than t links by more than half a millimetre."""
    c = np.asarray(curve_mm, float)
    if len(c) < 2:
        return None
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    want = link_mm * np.arange(1, t + 1)
    if want[-1] > arc[-1] + 0.5:
        return None
    want = np.minimum(want, arc[-1])
    return np.column_stack([np.interp(want, arc, c[:, k]) for k in range(3)])


def design_steps(schedule, link_length_m: float, n_links: int) -> dict[int, int]:
    """Design step t -> the last schedule row at t whole links inserted."""
    out = {}
    for r, (s, _) in enumerate(schedule):
        t = s / link_length_m
        if abs(t - round(t)) < 1e-6 and 1 <= round(t) <= n_links:
            out[int(round(t))] = r
    return out


def row_of_frames(n_frames: int, n_rows: int, source: str) -> int:
    """The frame index of row 0: the last ``n_rows`` frames are the rows' (frames taken
    before the run started, as rig-sim's first frames, lead)."""
    if n_frames < n_rows:
        raise InputError(source, None, f"has {n_frames} frames; the schedule has {n_rows} rows (one frame per "
                         "row expected, the last one after the last row)")
    return n_frames - n_rows


def measure(frames, sol, tracker, predicted=None, source: str = "frames") -> Measurement:
    """``frames``: an iterable of (image, name) in order (read one at a time: a long video
    is never held in memory); ``sol``: a LoadedSolution; ``tracker``: a FrameTracker;
    ``predicted``: the design's step errors (mm) if known. ``Measurement.last_image`` is
    the last design step's frame (for the overlay)."""
    from collections import deque

    R0, o = np.asarray(sol.base_rotation, float), np.asarray(sol.base_origin_m, float)
    path_mm = None if sol.path_points_m is None else np.asarray(sol.path_points_m, float) * 1e3
    steps = design_steps(sol.schedule, sol.link_length_m, sol.n_links)
    n_rows = len(sol.schedule)
    keep = n_rows - max(steps.values()) if steps else 1  # frames from the last step's to the end
    out = Measurement()
    results, names, tail = [], [], deque(maxlen=keep)
    for k, (img, name) in enumerate(frames):
        res = tracker.track(img)
        results.append(res)
        names.append(name)
        tail.append(img)
        if res.ok:
            out.frames_read += 1
            out.tracked.append((k, res.points_mm))
        else:
            out.frames_refused += 1
    if not results:
        raise InputError(source, None, "holds no frame")
    first = row_of_frames(len(results), n_rows, source)
    out.last_image = tail[0]
    link_mm = sol.link_length_m * 1e3
    for t, r in sorted(steps.items()):
        k = r + first
        res = results[k]
        m = StepMeasurement(t, r, names[k], float(sol.schedule[r][0]), None,
                            predicted_error_mm=None if predicted is None or t > len(predicted) else predicted[t - 1])
        if not res.ok:
            m.reason = res.reason
        else:
            ends = link_ends_base_mm(res.curve_mm, t, link_mm)
            m.curve_mm = res.curve_mm @ R0.T + o * 1e3
            if ends is None:
                m.reason = f"the tracked robot is {res.length_mm:.1f} mm long, shorter than {t} links"
            else:
                m.link_ends_mm = ends @ R0.T + o * 1e3
                if path_mm is not None:
                    m.error_mm = float(np.mean(np.linalg.norm(m.link_ends_mm - path_mm[1:t + 1], axis=1)))
        out.steps.append(m)
    return out
