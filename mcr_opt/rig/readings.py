"""Tracker readings in the run loop: timing, ``ERR``, plausibility, and the policy for
rows without a usable reading (docs/closed_loop.md, "Untrusted frames").

:class:`TrackerReadings` is the runner's one way to read a tracker, whatever its
protocol: it times the answer against its budget, applies the points-v1 rule for
``ERR`` and passes every frame through :class:`~mcr_opt.rig.plausibility.FramePlausibility`.
:class:`MissingReadings` is the policy of a closed-loop run for rows that go out without
a correction from a fresh, plausible frame. Both take their thresholds from
:class:`TrackerPolicy`, RIG.toml's ``[tracker]`` table (:func:`read_tracker_policy`).
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from .plausibility import FramePlausibility
from .transport import BadReply, RigFault


class TrackerLate(RigFault):
    """The tracker answered later than its budget: a tracker fault, found before the row goes out."""


class TrackerBlind(RigFault):
    """Too many rows of a closed-loop run went out without a usable reading."""


@dataclass(frozen=True)
class TrackerPolicy:
    """The ``[tracker]`` keys beyond the device's (docs/file-formats.md, docs/closed_loop.md)."""

    max_missing_in_row: int = 2  # open-loop rows allowed in a row (one more ends a closed-loop run)
    missing_window_rows: int = 20  # ... and at most this fraction of any window of rows:
    max_missing_fraction: float = 0.25
    answer_budget_s: float | None = None  # None: answer_budget_fraction of the period
    first_point_mm: float = 3.0  # FramePlausibility's bounds
    spacing_tolerance_mm: float = 2.0
    reach_tolerance_mm: float = 3.0
    length_slack_mm: float = 0.05  # a frame measured this much short keeps its whole count
    trust_radius_mm: float = 5.0  # RobotFrameCheck's bounds (closed loop)
    frozen_motion_mm: float = 0.05
    curvature_margin: float = 1.5

    answer_budget_fraction = 0.3  # of the period, when answer_budget_s is not given

    def budget_s(self, period_s: float) -> float:
        return self.answer_budget_fraction * period_s if self.answer_budget_s is None else self.answer_budget_s

    @property
    def allowed_in_window(self) -> int:
        """Open-loop rows allowed in any ``missing_window_rows`` consecutive rows."""
        return int(np.floor(self.max_missing_fraction * self.missing_window_rows + 1e-9))

    def plausibility(self) -> FramePlausibility:
        return FramePlausibility(self.first_point_mm, self.spacing_tolerance_mm, self.reach_tolerance_mm,
                                 self.length_slack_mm)


def read_tracker_policy(sec, period_s: float) -> TrackerPolicy:
    """The policy keys of a ``[tracker]`` :class:`~mcr_opt.fileio.Section` (the caller
    reads the device keys and calls ``finish``); a bad value raises InputError naming the
    file and key."""
    d = TrackerPolicy()
    budget = sec.raw("answer_budget_s", default=None)
    if budget is not None:
        budget = sec.number("answer_budget_s", min=0, min_exclusive=True)
        if budget >= period_s:
            raise sec.error("answer_budget_s", f"{budget:g} s is not shorter than the period "
                                               f"{period_s:g} s (1 / timing.rate_hz)")
    return TrackerPolicy(
        max_missing_in_row=int(sec.number("max_missing_in_row", d.max_missing_in_row, integer=True, min=0,
                                          max=100000)),
        missing_window_rows=int(sec.number("missing_window_rows", d.missing_window_rows, integer=True, min=1,
                                           max=100000)),
        max_missing_fraction=sec.number("max_missing_fraction", d.max_missing_fraction, min=0, max=1),
        answer_budget_s=budget,
        first_point_mm=sec.number("first_point_mm", d.first_point_mm, min=0, min_exclusive=True, max=1000),
        spacing_tolerance_mm=sec.number("spacing_tolerance_mm", d.spacing_tolerance_mm, min=0,
                                        min_exclusive=True, max=1000),
        reach_tolerance_mm=sec.number("reach_tolerance_mm", d.reach_tolerance_mm, min=0, min_exclusive=True,
                                      max=1000),
        length_slack_mm=sec.number("length_slack_mm", d.length_slack_mm, min=0, max=0.5),
        trust_radius_mm=sec.number("trust_radius_mm", d.trust_radius_mm, min=0, min_exclusive=True, max=1000),
        frozen_motion_mm=sec.number("frozen_motion_mm", d.frozen_motion_mm, min=0, max=100),
        curvature_margin=sec.number("curvature_margin", d.curvature_margin, min=1, max=100))


@dataclass
class Reading:
    """One tracker reading: ``points`` (n, 3) mm when usable, else None and ``reason``."""

    points: np.ndarray | None
    received: list | None  # what the tracker sent, for the log (None for ERR)
    reason: str | None  # why the reading is not usable (ERR, implausible); None when it is
    answer_s: float


class TrackerReadings:
    """Reads the tracker for the run loop (any :class:`~mcr_opt.rig.protocols.Tracker`).

    ``read(insertion_mm)``: one reading, timed from the query to the answer. An answer
    later than the budget (``answer_budget_s``, default 0.3 of the period) raises
    :class:`TrackerLate` - the row has not gone out; the second ``ERR`` in a row raises
    BadReply (points-v1); a frame :class:`FramePlausibility` refuses comes back as a
    reading without points and with the reason. ``probe()`` reads once before any current
    flows (the link's reply timeout only: no budget), and refuses an implausible frame
    outright there.
    """

    def __init__(self, tracker, policy: TrackerPolicy, period_s: float, clock):
        self.tracker = tracker
        self.policy = policy
        self.budget_s = policy.budget_s(period_s)
        self.check = policy.plausibility()
        self.clock = clock
        self._errors_in_row = 0

    def probe(self) -> None:
        reading = self._read(0.0, budget=False)
        if reading.points is None and reading.received is not None:
            raise BadReply(f"tracker: before any insertion, {reading.reason}")

    def read(self, insertion_mm: float) -> Reading:
        return self._read(insertion_mm, budget=True)

    def _read(self, insertion_mm: float, budget: bool) -> Reading:
        t0 = self.clock()
        points, why = self.tracker.read_points()
        answer_s = self.clock() - t0
        if budget and answer_s > self.budget_s:
            raise TrackerLate(f"tracker answered after {answer_s:.3f} s, beyond its budget of "
                              f"{self.budget_s:.3f} s (answer_budget_s): stopping before the row goes out")
        if points is None:
            self._errors_in_row += 1
            if self._errors_in_row >= 2:
                raise BadReply(f"tracker: answered ERR twice in a row ({why})")
            return Reading(None, None, f"tracker ERR: {why}", answer_s)
        self._errors_in_row = 0
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        why = self.check.reason(points, insertion_mm)
        if why:
            return Reading(None, points.tolist(), f"implausible frame: {why}", answer_s)
        return Reading(points, points.tolist(), None, answer_s)


class MissingReadings:
    """The policy of a closed-loop run for open-loop rows: rows that went out without a
    correction from a fresh, plausible frame (a missing or implausible reading, a
    controller failure, a correction that was late or refused).

    ``note(row, reason)`` after every row's decision (``reason`` None for a corrected
    row) raises :class:`TrackerBlind` - before that row goes out - when more than
    ``max_missing_in_row`` rows in a row, or more than ``max_missing_fraction`` of any
    ``missing_window_rows`` consecutive rows, would be open loop. ``summary()`` counts the rows
    that really were closed loop, and the open ones by kind.
    """

    def __init__(self, policy: TrackerPolicy):
        self.policy = policy
        self.closed_rows = 0
        self.open_rows = 0
        self.kinds: Counter = Counter()
        self._in_row = 0
        self._window: deque = deque(maxlen=policy.missing_window_rows)

    def note(self, row: int, reason: str | None) -> None:
        p = self.policy
        self._window.append(reason is not None)
        if reason is None:
            self.closed_rows += 1
            self._in_row = 0
            return
        self._in_row += 1
        in_window = sum(self._window)
        if self._in_row > p.max_missing_in_row:
            raise TrackerBlind(f"row {row}: {self._in_row} rows in a row without a usable reading "
                               f"(max_missing_in_row {p.max_missing_in_row}); last: {reason}")
        if in_window > p.allowed_in_window:
            raise TrackerBlind(f"row {row}: {in_window} of the last {len(self._window)} rows without a usable "
                               f"reading (more than max_missing_fraction {p.max_missing_fraction:g} of "
                               f"missing_window_rows {p.missing_window_rows}); last: {reason}")
        self.open_rows += 1
        self.kinds[reason.split(":", 1)[0]] += 1

    def summary(self) -> dict:
        return {"closed_loop_rows": self.closed_rows, "open_loop_rows": self.open_rows,
                "open_loop_by_kind": dict(self.kinds)}
