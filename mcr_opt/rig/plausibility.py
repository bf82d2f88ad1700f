"""Is a tracker frame a shape this robot can have right now? (docs/closed_loop.md, "Untrusted frames")

The tracker is untrusted input: a frame that is well-formed (finite numbers, the count it
announces) can still be wrong - a camera that saw glare, lost part of the robot behind an
occlusion, fitted a second dark object, answered with the previous frame, or listed the
points tip first. :class:`FramePlausibility` is the one check every frame passes through
before the controller sees it, whatever protocol delivered it (``points-v1``, a camera,
...): the runner applies it to every reading; a protocol or a tool may call it too.
"""

from __future__ import annotations

import math

import numpy as np

# The contract of the points (docs/file-formats.md, points-v1): one point every 1 mm of
# arc from the insertion point, so n = the inserted length in mm, rounded down. A
# micrometre of slack for the floating-point sum of the inserter's steps.
SPACING_MM = 1.0
_COUNT_SLACK_MM = 1e-6


class FramePlausibility:
    """The plausibility check of one tracker frame.

    Public API::

        check = FramePlausibility(first_point_mm=3.0, spacing_tolerance_mm=2.0,
                                  reach_tolerance_mm=3.0)
        why = check.reason(points_mm, insertion_mm)   # None: plausible; else one sentence
        check.expected_count(insertion_mm)            # floor(insertion / 1 mm)

    ``points_mm``: the frame as the protocol parsed it, an (n, 3) array in mm in the
    robot's base frame (insertion point at the origin), point i at arc (i + 1) mm;
    ``insertion_mm``: what the inserter has really pushed out when the frame was taken
    (the runner's step count / steps_per_mm). The frame is plausible when all hold:

    1. **count**: n equals the inserted millimetres rounded down, or the count of a
       length measured up to ``length_slack_mm`` short (a tracker's count is its measured
       length rounded down: at a whole millimetre a hair short is one point fewer); an
       occluded tip, ``OK 0`` with the robot out fail here (a repeated frame is the
       closed loop's :class:`~mcr_opt.rig.frame_judge.RobotFrameCheck`'s to find);
    2. **finite**: every coordinate is a finite number;
    3. **first point**: the first point is within ``first_point_mm`` of the insertion
       point (it lies 1 mm of arc from it; a frame listed tip first fails here);
    4. **spacing**: every distance between consecutive points is at most
       1 mm + ``spacing_tolerance_mm`` (a chord is never longer than its arc: a gap, a
       jump to a second object), and, over 10 spacings or more, their mean between
       1 mm - ``spacing_tolerance_mm``/4 and 1 mm + ``spacing_tolerance_mm``/2 (a frame
       shrunk or stretched by a wrong scale; noise makes the mean of chords a little
       longer than 1 mm, never shorter);
    5. **reach**: every point i is within (i + 1) mm + ``reach_tolerance_mm`` of the
       insertion point: the robot cannot be farther out than its inserted arc (huge
       coordinates, points a metre away).

    The defaults leave room for a tracker noise of 0.25 mm per coordinate (a false
    refusal of a correct 50-point frame is below 1e-6); the runner reads them from
    RIG.toml's ``[tracker]`` table. A refused frame is a missing reading: the reason is
    logged and the missing-reading policy (:mod:`mcr_opt.rig.readings`) decides.
    """

    def __init__(self, first_point_mm: float = 3.0, spacing_tolerance_mm: float = 2.0,
                 reach_tolerance_mm: float = 3.0, length_slack_mm: float = 0.05):
        for name, value in (("first_point_mm", first_point_mm), ("spacing_tolerance_mm", spacing_tolerance_mm),
                            ("reach_tolerance_mm", reach_tolerance_mm)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        self.first_point_mm = float(first_point_mm)
        self.spacing_tolerance_mm = float(spacing_tolerance_mm)
        self.reach_tolerance_mm = float(reach_tolerance_mm)
        if not (math.isfinite(length_slack_mm) and 0 <= length_slack_mm < SPACING_MM):
            raise ValueError(f"length_slack_mm must be in [0, 1) mm, got {length_slack_mm!r}")
        self.length_slack_mm = float(length_slack_mm)

    @staticmethod
    def expected_count(insertion_mm: float) -> int:
        """The number of points a correct frame has at this insertion."""
        return max(0, int(math.floor(insertion_mm / SPACING_MM + _COUNT_SLACK_MM)))

    def reason(self, points_mm, insertion_mm: float) -> str | None:
        """None when the frame is plausible, else why not (one sentence, for the log)."""
        pts = np.asarray(points_mm, dtype=float).reshape(-1, 3)
        n, want = len(pts), self.expected_count(insertion_mm)
        short = self.expected_count(insertion_mm - self.length_slack_mm)
        if not short <= n <= want:
            return f"{n} points with {insertion_mm:.3f} mm inserted (expected {want}: one per whole mm)"
        if n == 0:
            return None
        if not np.all(np.isfinite(pts)):
            return "a coordinate is not a finite number"
        with np.errstate(over="ignore", invalid="ignore"):  # huge values: compared, never used
            radius = np.linalg.norm(pts, axis=1)
            if not radius[0] <= self.first_point_mm:
                return (f"first point {_mm(radius[0])} from the insertion point "
                        f"(at most first_point_mm {self.first_point_mm:g})")
            arcs = SPACING_MM * np.arange(1, n + 1)
            over = np.flatnonzero(~(radius <= arcs + self.reach_tolerance_mm))
            if len(over):
                i = int(over[0])
                return (f"point {i + 1} is {_mm(radius[i])} from the insertion point, beyond its arc "
                        f"{arcs[i]:g} mm + reach_tolerance_mm {self.reach_tolerance_mm:g}")
            if n >= 2:
                gaps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
                worst = int(np.argmax(gaps))
                if gaps[worst] > SPACING_MM + self.spacing_tolerance_mm:
                    return (f"points {worst + 1} and {worst + 2} are {_mm(gaps[worst])} apart "
                            f"(at most 1 mm + spacing_tolerance_mm {self.spacing_tolerance_mm:g})")
                mean, tol = float(np.mean(gaps)), self.spacing_tolerance_mm
                if len(gaps) >= 10 and not SPACING_MM - tol / 4 <= mean <= SPACING_MM + tol / 2:
                    return (f"mean spacing {mean:.3f} mm (between 1 mm - spacing_tolerance_mm / 4 and "
                            f"1 mm + spacing_tolerance_mm / 2, {SPACING_MM - tol / 4:.3g}..{SPACING_MM + tol / 2:.3g})")
        return None


def _mm(value: float) -> str:
    return f"{value:.4g} mm"
