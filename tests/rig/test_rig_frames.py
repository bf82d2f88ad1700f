"""Frames judged against the robot (docs/closed_loop.md, "Frames judged against the robot"):
a frozen camera, a mirrored image and a body folded back on itself each stop a
closed-loop run with the reason, the coils at zero and no correction beyond the row
limit; a clean run, and one whose lengths are measured 0.01 mm short, complete. End to
end on the simulated rig (the plant is the replay), a fake tracker behind its terminal."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from mcr_opt.rig.frame_judge import LAG_CUSUM, POLICY, RobotFrameCheck, max_curvature_per_mm
from mcr_opt.rig.plausibility import FramePlausibility
from small_solutions import design_of, small_solution
from test_rig_closed_loop import plant_rig, run, write_rig
from test_rig_runner import assert_log_complete, assert_switched_off
from test_rig_tracker_faults import RATE_HZ, TRACKER_KEYS, faulty_run, fmt, parse, strict_log

# 10 mT per axis: the strongest field bends this floppy robot by at most 96 degrees over
# 10 mm (so a fold is beyond it); the schedule needs at most 7.8 mT.
MAX_FIELD_MT = 10.0
FROM_ROW = 12  # at 5 Hz (test_rig_tracker_faults: a loaded machine may make a correction late at 10 Hz)


def judged_run(tmp_path, corrupt, from_row=FROM_ROW, tracker_keys=TRACKER_KEYS):
    """A closed-loop run whose tracker's frames from ``from_row`` on pass through
    ``corrupt(points, previous_points)`` (the real previous frame); the coils must end
    safe and no row's correction change beyond the row limit, whatever it does."""
    code, entries, _ = faulty_run(tmp_path, lambda reply, row, prev: fmt(corrupt(parse(reply), parse(prev))),
                                  from_row=from_row, tracker_keys=tracker_keys, max_field_mT=MAX_FIELD_MT)
    return code, entries


def fold_back(points, previous):
    """The second half of the body folded back along the first."""
    j = len(points) // 2
    out = points.copy()
    out[j:] = points[j] - (points[j:] - points[j]) + np.array([0.3, 0.0, 0.0])
    return out


def mirrored(points, previous):
    return points * np.array([-1.0, 1.0, 1.0])


def frozen(points, previous):
    return previous


def frozen_extended(points, previous):
    """The last frame with one point added along its tip's direction."""
    tip = previous[-1] + (previous[-1] - previous[-2])
    return np.vstack([previous, tip])


# (corrupt, kind, rows it may take): a mirror image is told from the truth only once the
# shape is bent (1 mm rms off its reflection); until then the two agree within the noise
CASES = {"frozen": (frozen, "frozen", 0), "frozen, extended": (frozen_extended, "frozen", 0),
         "mirrored": (mirrored, "mirrored", 3), "fold-back": (fold_back, "fold-back", 0)}


@pytest.mark.parametrize("name", list(CASES))
def test_wrong_frames_stop_the_run_with_the_reason(tmp_path, name):
    corrupt, kind, rows_late = CASES[name]
    assert POLICY[kind] == "stop"
    code, entries = judged_run(tmp_path, corrupt)
    assert code == 1
    end = entries[-1]
    assert FROM_ROW <= end["row_in_progress"] <= FROM_ROW + rows_late
    assert_log_complete(entries, end["row_in_progress"])  # the refused row never went out
    assert end["outcome"] == "fault"
    assert "FrameRefused" in end["reason"] and f"{kind}:" in end["reason"], end["reason"]
    rows = [e for e in entries if e["event"] == "row"]
    assert not any("refused" in e["closed_loop"]["status"] or "implausible" in e["closed_loop"]["status"]
                   for e in rows)


@pytest.mark.parametrize("short", [False, True])
def test_clean_and_hair_short_runs_complete(tmp_path, short):
    """Lengths measured 0.01 mm short: at every whole millimetre the frame has one point
    fewer (its count is the measured length rounded down) and is still accepted."""
    # a loaded machine may make corrections late (open-loop rows, not refusals): no limit on those here
    lenient = {**TRACKER_KEYS, "max_missing_in_row": 20, "max_missing_fraction": 1.0}
    code, entries = judged_run(tmp_path, (lambda p, prev: p[:-1]) if short else (lambda p, prev: p), from_row=1,
                               tracker_keys=lenient)
    assert code == 0
    rows = [e for e in entries if e["event"] == "row"]
    assert len(rows) == 20
    # none refused (a row of a loaded machine may go out open loop for a late correction)
    assert not any("refused" in e["closed_loop"]["status"] or "implausible" in e["closed_loop"]["status"]
                   for e in rows)
    assert max(e["closed_loop"].get("predicted_distance_mm", 0.0) for e in rows) < 2.0
    if short:
        assert len(rows[10]["measured_points_mm"]) == 9  # 10 mm inserted, measured 9.99 mm


PANCREATIC = Path(__file__).resolve().parents[1] / "reference" / "pancreatic_duct.solution.json"


def lagged_run(tmp_path, lag: bool):
    """The shipped pancreatic design (its bend changes the shape row by row by more than
    the noise) in closed loop; with ``lag`` every reply is the previous row's true frame
    (k - 1 points at k mm, a real earlier shape), else a true frame one point short (a
    length measured a hair short): the two have the same count, only the shape differs."""
    sol = tmp_path / "solution.json"
    shutil.copy(PANCREATIC, sol)
    sim, _ = plant_rig(sol)
    with sim:
        real = sim.tracker.responder.respond
        state = {"previous": None}

        def respond(line):
            reply = real(line)
            if lag:
                out = reply if state["previous"] is None else state["previous"]
            else:
                out = fmt(parse(reply)[:-1]) if len(parse(reply)) else reply
            state["previous"] = reply
            return out

        sim.tracker.responder.respond = respond
        log = tmp_path / "run.jsonl"
        lenient = {**TRACKER_KEYS, "max_missing_in_row": 50, "max_missing_fraction": 1.0}
        code = run(sol, write_rig(sim, tmp_path, rate_hz=RATE_HZ, tracker_keys=lenient), log, "--closed-loop",
                   sim=sim)
        assert_switched_off(sim)
    return code, strict_log(log)


@pytest.mark.parametrize("lag", [True, False])
def test_a_tracker_one_row_late_stops_and_a_hair_short_one_passes(tmp_path, lag):
    code, entries = lagged_run(tmp_path, lag)
    rows = [e for e in entries if e["event"] == "row"]
    end = entries[-1]
    if not lag:
        assert code == 0 and len(rows) == 50, end
        assert not any("refused" in e["closed_loop"]["status"] for e in rows)
        assert max(e["closed_loop"].get("lag_cusum", 0.0) for e in rows) < LAG_CUSUM / 2
        return
    assert code == 1
    assert end["outcome"] == "fault" and "FrameRefused" in end["reason"] and "lagged:" in end["reason"], end
    assert_log_complete(entries, end["row_in_progress"])  # the row it was read for never went out
    assert end["row_in_progress"] < 30, end["row_in_progress"]


# ----------------------------------------------------------------------------- the judge alone
def arc(n, radius_mm, plane_sign=1.0):
    """n points every 1 mm along a circle of ``radius_mm`` from the origin along +z, bending
    towards +x (or -x)."""
    s = np.arange(1, n + 1, dtype=float)
    return np.column_stack([plane_sign * radius_mm * (1 - np.cos(s / radius_mm)), np.zeros(n),
                            radius_mm * np.sin(s / radius_mm)])


def test_curvature_bound_is_the_closed_form():
    """One link: the bend per length is m B / (k L), the moment the field makes over the
    stiffness (a hand computation for the small robot's two links)."""
    design, _ = design_of(small_solution_path())
    B = 0.01
    m = np.linalg.norm(design.moments_body_Am2, axis=1)
    k = design.joint_stiffness[:, 0]
    expect = max((m[0] + m[1]) * B / (k[0] * design.link_length_m), m[1] * B / (k[1] * design.link_length_m))
    assert max_curvature_per_mm(design, B) == pytest.approx(expect * 1e-3)


def small_solution_path(_cache={}):
    import tempfile
    from pathlib import Path

    if "p" not in _cache:
        _cache["p"] = small_solution(Path(tempfile.mkdtemp()))
    return _cache["p"]


def test_judge_refuses_each_kind_and_accepts_noise():
    rng = np.random.default_rng(1)
    check = RobotFrameCheck(max_curvature_per_mm=1 / 40, noise_mm=0.2, trust_radius_mm=5.0)
    true = arc(40, 60.0)
    # 200 noisy true frames (0.2 mm a coordinate): none refused
    for _ in range(200):
        check._last = None
        assert check.judge(true + rng.normal(0, 0.2, true.shape), true) is None
    check._last = None
    assert check.judge(true, true) is None
    assert check.judge(true, arc(40, 59.0)).kind == "frozen"  # the same frame, the prediction moved
    check._last = None
    assert check.judge(arc(40, 60.0, -1.0), true).kind == "mirrored"
    check._last = None
    assert check.judge(arc(40, 8.0), arc(40, 8.0)).kind == "curvature"  # 1/8 per mm: beyond 1.5 / 40
    check._last = None
    drift = np.column_stack([6.0 * (np.arange(1, 41) / 40.0) ** 2, np.zeros(40), np.zeros(40)])  # gentle, 6 mm at the tip
    assert check.judge(true + drift, true).kind == "trust radius"
    check._last = None
    folded = true.copy()
    folded[20:] = true[19] - (true[20:] - true[19])
    assert check.judge(folded, None).kind == "fold-back"
    # no motion predicted: a noise-free tracker may repeat a frame (a still, straight robot)
    check._last = None
    assert check.judge(true, true) is None and check.judge(true, true) is None


def test_a_hair_short_length_keeps_its_count():
    check = FramePlausibility()
    pts = np.column_stack([np.zeros(11), np.zeros(11), np.arange(1.0, 12.0)])
    assert check.reason(pts, 12.0) is None  # measured 11.99 mm: 11 points
    assert check.reason(pts[:10], 12.0) is not None  # two short: an occluded tip
    assert check.reason(pts, 11.5) is None
    assert math.isclose(check.length_slack_mm, 0.05)


def test_a_hold_with_predictions_that_barely_move_is_never_called_late():
    """Thousands of rows whose predictions move less than the noise can tell (a ramp on a
    fully inserted robot, a hold): the lag test does not run there, so its CUSUM cannot
    drift into a false stop on a true tracker."""
    rng = np.random.default_rng(0)
    check = RobotFrameCheck(max_curvature_per_mm=1.0, noise_mm=0.2)
    base = np.column_stack([np.zeros(40), np.zeros(40), np.arange(1.0, 41.0)])
    move = np.zeros((40, 3))
    move[-5:, 0] = 1.0
    for r in range(3000):
        pred = base + move * 1e-3 * r
        verdict = check.judge(pred + rng.normal(0.0, 0.2, pred.shape), pred, row=r)
        assert verdict is None, (r, verdict)
