"""The tracker as untrusted input (docs/closed_loop.md, "Untrusted frames"): frames that are
well-formed and wrong, a blind or late tracker, the missing-reading policy, the row limit
of the correction on every path, and a run log that is always valid JSON. End to end on
the simulated rig, with a fake tracker behind a pseudo-terminal."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.rig.closed_loop import ClosedLoopController, NonFinite
from mcr_opt.rig.plausibility import FramePlausibility
from mcr_opt.rig.runner import RunLog
from mcr_opt.rig.instrument_sims import SimulatedRig
from mcr_opt.rig_conditions import RigCondition
from mcr_opt.replay.chain import replay
from test_rig_closed_loop import OPEN_LOOP_HZ, design_of, plant_rig, run, small_solution, write_rig
from test_rig_runner import assert_log_complete, assert_switched_off

STEP_T = 2e-3  # [closed_loop] max_correction_step_mT, default
# 5 Hz and nearly a period of budget: a loaded machine delays the fake tracker's answers.
RATE_HZ = 5.0
TRACKER_KEYS = {"answer_budget_s": 0.19}
STRAY = RigCondition(field_offset_T=(0.0, 2e-3, -3e-3))  # large corrections: the row limit acts


def parse(reply: str) -> np.ndarray:
    parts = reply.split()
    return np.array([[float(v) for v in p.split(",")] for p in parts[2:]]).reshape(-1, 3)


def fmt(points) -> str:
    return f"OK {len(points)}" + "".join(f" {x!r},{y!r},{z!r}" for x, y, z in np.asarray(points, float).tolist())


def strict_log(path) -> list[dict]:
    """The run log, refusing the Infinity / NaN that JSON does not have."""
    def refuse(name):
        raise ValueError(f"not JSON: {name}")
    return [json.loads(line, parse_constant=refuse) for line in path.read_text().splitlines()]


def assert_row_limit(entries, sol):
    """No row's field moved off the schedule by more than the row limit from the last
    row's (what the supplies were sent, against the solution's schedule)."""
    sched = np.array([r["field_T"] for r in json.loads(sol.read_text())["schedule"]])
    rows = [e for e in entries if e["event"] == "row"]
    corr = np.array([e["field_T"] for e in rows]).reshape(-1, 3) - sched[:len(rows)]
    jumps = np.abs(np.diff(np.vstack([np.zeros(3), corr]), axis=0))
    assert np.max(jumps, initial=0.0) <= STEP_T + 1e-12, np.max(jumps)


def faulty_run(tmp_path, corrupt, condition=None, tracker_keys=TRACKER_KEYS, from_row=5, **rig_keys):
    """A closed-loop run whose tracker's replies from ``from_row`` on pass through
    ``corrupt(reply, row, previous_reply)``; the coils must end safe whatever it does.
    ``rig_keys``: more keys of the rig file (SimulatedRig.rig_toml)."""
    sol = small_solution(tmp_path)
    sim, plant = plant_rig(sol, condition)
    with sim:
        real = sim.tracker.responder.respond
        state = {"calls": 0, "previous": None}

        def respond(line):
            state["calls"] += 1
            row = state["calls"] - 2  # the first POINTS? is the probe before any current
            reply = real(line)
            out = corrupt(reply, row, state["previous"]) if row >= from_row else reply
            state["previous"] = reply
            return out

        sim.tracker.responder.respond = respond
        log = tmp_path / "run.jsonl"
        code = run(sol, write_rig(sim, tmp_path, tracker_keys=tracker_keys, rate_hz=RATE_HZ, **rig_keys), log,
                   "--closed-loop", sim=sim)
        assert_switched_off(sim)
        commands = {axis: inst.commands() for axis, inst in sim.supplies.items()}
    entries = strict_log(log)
    assert_row_limit(entries, sol)
    return code, entries, commands


# ----------------------------------------------------------------------------- each class ends the run
FAULTS = {
    "huge coordinates": (lambda reply, row, prev: fmt(parse(reply) * 1e154), "implausible frame: first point"),
    "tip first": (lambda reply, row, prev: fmt(parse(reply)[::-1]), "implausible frame: first point"),
    "blind, OK 0": (lambda reply, row, prev: "OK 0", "implausible frame: 0 points with 12.000 mm"),
    "a metre away": (lambda reply, row, prev: fmt(parse(reply) + 1e6), "implausible frame: first point"),
    "a second object": (lambda reply, row, prev: fmt(np.vstack([parse(reply)[:-2], [[30.0, 0, 40.0]] * 2])),
                        "implausible frame: point"),
}


@pytest.mark.parametrize("name", list(FAULTS))
def test_wrong_frames_end_the_run_after_the_stated_count(tmp_path, name):
    """Wrong frames from row 10 on: rows 10 and 11 go out open loop (the reason logged,
    the correction ramping back within the row limit), row 12 - the third in a row, beyond max_missing_in_row
    2 - ends the run before it goes out."""
    corrupt, reason = FAULTS[name]
    code, entries, commands = faulty_run(tmp_path, corrupt, STRAY, from_row=10)
    assert code == 1
    end = assert_log_complete(entries, 12)
    assert end["outcome"] == "fault" and end["row_in_progress"] == 12
    assert "TrackerBlind" in end["reason"] and "max_missing_in_row 2" in end["reason"]
    assert reason in end["reason"], end["reason"]
    rows = [e for e in entries if e["event"] == "row"]
    for e in rows[10:12]:
        assert e["closed_loop"]["status"].startswith("open loop (implausible frame")
        assert e["tracker"].startswith("implausible frame")
    assert all(e["closed_loop"]["status"] == "corrected" for e in rows[:10])
    assert end["closed_loop"] == {"closed_loop_rows": 10, "open_loop_rows": 2,
                                  "open_loop_by_kind": {"implausible frame": 2}}
    for axis in "xyz":  # row 12 never reached the supplies: the zero at start, rows 0-11, the shutdown
        assert sum(c.startswith("CURR ") for c in commands[axis]) == 1 + 12 + 1


def test_err_every_other_row_ends_on_the_fraction(tmp_path):
    """ERR on every other row is never two in a row, but a loop blind half the time:
    more than 0.25 of 20 rows (5) open loop ends the run at the sixth."""
    code, entries, _ = faulty_run(tmp_path, lambda reply, row, prev: "ERR glare" if row % 2 else reply)
    assert code == 1
    end = entries[-1]
    assert "TrackerBlind" in end["reason"] and "max_missing_fraction 0.25" in end["reason"]
    assert end["row_in_progress"] == 15  # ERR at rows 5, 7, 9, 11, 13: allowed; 15: the sixth
    rows = [e for e in entries if e["event"] == "row"]
    assert [e["row"] for e in rows if e["closed_loop"]["status"].startswith("open loop (tracker ERR")] == \
        [5, 7, 9, 11, 13]
    assert all(e["measured_points_mm"] is None for e in rows if e["row"] in (5, 7))


def test_a_late_tracker_is_a_tracker_fault_before_the_row_goes_out(tmp_path):
    sol = small_solution(tmp_path)
    sim, plant = plant_rig(sol)
    with sim:
        sim.tracker.inject("delay", match="POINTS?", after=6, delay_s=0.4)  # the probe + rows 0-4: on time
        log = tmp_path / "run.jsonl"
        rig = write_rig(sim, tmp_path, tracker_keys=TRACKER_KEYS, rate_hz=RATE_HZ, reply_timeout_s=1.0)
        assert run(sol, rig, log, "--closed-loop", sim=sim) == 1
        assert_switched_off(sim)
        for inst in sim.supplies.values():  # row 5's currents were never sent
            assert sum(c.startswith("CURR ") for c in inst.commands()) == 1 + 5 + 1
    end = assert_log_complete(strict_log(log), 5)
    assert "TrackerLate" in end["reason"] and "answer_budget_s" in end["reason"]
    assert "suspended" not in end["reason"]


def test_an_implausible_tracker_is_refused_before_any_current(tmp_path):
    sol = small_solution(tmp_path)
    sim, plant = plant_rig(sol)
    with sim:
        sim.tracker.responder.respond = lambda line: "OK 2 0,0,1 0,0,2"  # a robot before any insertion
        log = tmp_path / "run.jsonl"
        assert run(sol, write_rig(sim, tmp_path, rate_hz=RATE_HZ), log, "--closed-loop", sim=sim) == 1
        for inst in sim.supplies.values():
            assert "OUTP ON" not in inst.commands() and not any(c.startswith("CURR 0.") for c in inst.commands())
    end = strict_log(log)[-1]
    assert "before any insertion" in end["reason"] and "2 points" in end["reason"]


def test_open_loop_runs_log_implausible_frames_and_go_on(tmp_path):
    """Without --closed-loop nothing steers on the frames: they are checked and the
    reason logged, and the run completes."""
    sol = small_solution(tmp_path)
    sim, plant = plant_rig(sol)
    with sim:
        real = sim.tracker.responder.respond
        calls = {"n": 0}

        def respond(line):
            calls["n"] += 1
            return "OK 0" if calls["n"] > 7 else real(line)

        sim.tracker.responder.respond = respond
        log = tmp_path / "run.jsonl"
        # open loop: no correction to compute, the open-loop tests' 10 Hz
        assert run(sol, write_rig(sim, tmp_path, rate_hz=OPEN_LOOP_HZ), log, sim=sim) == 0
    rows = [e for e in strict_log(log) if e["event"] == "row"]
    assert len(rows) == 20 and all("closed_loop" not in e for e in rows)
    assert [e["row"] for e in rows if "tracker" in e] == list(range(6, 20))
    assert rows[6]["tracker"].startswith("implausible frame: 0 points with 6.000 mm")


# ----------------------------------------------------------------------------- below the threshold
def test_isolated_wrong_frames_go_out_open_loop_and_are_counted(tmp_path):
    code, entries, _ = faulty_run(
        tmp_path, lambda reply, row, prev: fmt(parse(reply)[::-1]) if row in (8, 9, 14) else reply, STRAY)
    assert code == 0
    rows = [e for e in entries if e["event"] == "row"]
    assert len(rows) == 20
    open_rows = [e["row"] for e in rows if e["closed_loop"]["status"] != "corrected"]
    assert open_rows == [8, 9, 14]
    assert entries[-1]["closed_loop"] == {"closed_loop_rows": 17, "open_loop_rows": 3,
                                          "open_loop_by_kind": {"implausible frame": 3}}
    assert entries[-1]["outcome"] == "completed"


def test_policy_thresholds_come_from_the_rig_file(tmp_path):
    """max_missing_in_row 0: the first wrong frame ends the run."""
    code, entries, _ = faulty_run(tmp_path, lambda reply, row, prev: "OK 0",
                                  tracker_keys={**TRACKER_KEYS, "max_missing_in_row": 0})
    assert code == 1 and entries[-1]["row_in_progress"] == 5
    assert "max_missing_in_row 0" in entries[-1]["reason"]


@pytest.mark.parametrize("key, value", [
    ("max_missing_in_row", -1), ("max_missing_in_row", 1.5), ("missing_window_rows", 0),
    ("max_missing_fraction", 1.5), ("answer_budget_s", 0.2), ("answer_budget_s", 0),
    ("first_point_mm", -1.0), ("spacing_tolerance_mm", "wide"), ("reach_tolerance_mm", 0)])
def test_bad_policy_values_exit_2_naming_the_key(tmp_path, capsys, key, value):
    sol = small_solution(tmp_path)
    with SimulatedRig(tracker=True) as sim:
        rig = write_rig(sim, tmp_path, tracker_keys={key: value})
        assert run(sol, rig, tmp_path / "run.jsonl", "--closed-loop", sim=sim) == 2
        assert all(not inst.commands() for inst in sim.instruments.values())
    err = capsys.readouterr().err
    assert str(rig) in err and f"tracker.{key}" in err and "Traceback" not in err


def test_dry_run_closed_loop_sees_a_plausible_robot(tmp_path, capsys):
    sol = small_solution(tmp_path)
    with SimulatedRig(tracker=True) as sim:
        rig = write_rig(sim, tmp_path)
        assert main(["run", str(sol), "--rig", str(rig), "--dry-run", "--closed-loop"]) == 0
    assert "POINTS?" in capsys.readouterr().out


# ----------------------------------------------------------------------------- the pieces
def test_plausibility_passes_every_true_frame_and_refuses_each_wrong_one(tmp_path):
    """True frames: the design's own replay at every row, as the tracker samples it, with
    0.25 mm of noise per coordinate (200 draws each): none refused. Each kind of wrong
    frame made from them: refused, with its reason."""
    from mcr_opt.rig.closed_loop import resample_arcs

    sol = small_solution(tmp_path)
    design, loaded = design_of(sol)
    check = FramePlausibility()
    rng = np.random.default_rng(1)
    R0 = np.asarray(design.base_rotation)
    frames = [resample_arcs((f.points_m - design.base_origin_m) @ R0, 1e-3, f.insertion_m) * 1e3
              for f in replay(design, loaded.schedule, 10).frames]
    refused = 0
    for (s, _), pts in zip(loaded.schedule, frames):
        for _ in range(200):
            refused += check.reason(pts + rng.normal(0, 0.25, pts.shape), s * 1e3) is not None
    assert refused == 0
    pts, ins = frames[-1], loaded.schedule[-1][0] * 1e3
    assert check.reason(pts, ins) is None and len(pts) == 20
    wrong = {"points": pts[:-2], "first point": pts[::-1], "not a finite": np.where(pts > 5, np.inf, pts),
             "beyond its arc": np.vstack([pts[:-1], pts[-1:] * 1e154]),
             "apart": np.vstack([pts[:10], pts[10:] + [5.0, 0, 0]]), "mean spacing": pts * 0.4}
    for reason, frame in wrong.items():
        why = check.reason(frame, ins)
        assert why is not None and reason in why, (reason, why)
    assert check.reason(pts, ins + 2.0) is not None  # two rows old (one row old has a hair-short length's
    # count: the closed loop finds it frozen, test_rig_frames.py)
    assert FramePlausibility.expected_count(5.9999999) == 6 and FramePlausibility.expected_count(5.99) == 5
    with pytest.raises(ValueError):
        FramePlausibility(first_point_mm=math.nan)


def _controller(tmp_path, allowed=None):
    sol = small_solution(tmp_path)
    design, loaded = design_of(sol)
    return ClosedLoopController(design, loaded.schedule, max_field_T=np.full(3, 0.03), allowed=allowed), loaded


def test_controller_refuses_non_finite_arithmetic_and_keeps_its_state(tmp_path):
    """Points beyond the plausibility check's reach (1e160 mm): the squares overflow;
    the step raises instead of proposing, and the estimate is as before."""
    ctl, loaded = _controller(tmp_path)
    for r in range(6):
        n = int(np.floor(ctl.insertion * 1e3 + 1e-9))
        ctl.sent(r, ctl.step(r, np.column_stack([np.zeros(n), np.zeros(n), np.arange(1, n + 1)])).field_T)
    before = (ctl.theta.copy(), ctl.info.copy(), ctl.q.copy())
    n = int(np.floor(ctl.insertion * 1e3 + 1e-9))
    with pytest.raises(NonFinite):
        ctl.step(6, np.full((n, 3), 1e160))
    for a, b in zip(before, (ctl.theta, ctl.info, ctl.q)):
        np.testing.assert_array_equal(a, b)


def test_fallback_ramps_back_within_the_row_limit(tmp_path):
    ctl, loaded = _controller(tmp_path)
    ctl.correction = np.array([5e-3, -3e-3, 0.5e-3])
    seen = [ctl.correction.copy()]
    for r in range(4):
        c = ctl.fallback(r)
        ctl.sent(r, c.field_T)
        seen.append(ctl.correction.copy())
    np.testing.assert_allclose(seen, [[5e-3, -3e-3, 0.5e-3], [3e-3, -1e-3, 0], [1e-3, 0, 0], [0, 0, 0],
                                      [0, 0, 0]], atol=1e-15)


def test_a_binding_current_limit_keeps_the_row_limit(tmp_path):
    """The current check binds: the correction goes from the last one toward the target as
    far as the check allows (checked against a fine scan of the same segment), never
    a rescaled whole correction."""
    limit_A, coil = 4.0, np.array([[2.0, 0.3, 0.0], [0.0, 2.0, 0.0], [0.4, 0.0, 2.0]])  # mT/A

    def allowed(B):
        return bool(np.all(np.abs(np.linalg.solve(coil, np.asarray(B) * 1e3)) <= limit_A))

    ctl, loaded = _controller(tmp_path, allowed)
    rng = np.random.default_rng(4)
    for trial in range(40):
        r = int(rng.integers(len(loaded.schedule)))
        B_sched = np.asarray(loaded.schedule[r][1])
        prev = rng.uniform(-1.5e-3, 1.5e-3, 3)
        if not allowed(B_sched + prev):
            continue
        ctl.correction = prev
        target = prev + rng.uniform(-6e-3, 6e-3, 3)
        limited: list = []
        B = ctl._within_limits(B_sched, target, limited)
        corr = B - B_sched
        assert allowed(B) and np.all(np.abs(corr - prev) <= STEP_T + 1e-15)
        stepped = prev + np.clip(target - prev, -STEP_T, STEP_T)
        if "current" in limited:
            ts = np.linspace(0, 1, 2001)
            best = max(t for t in ts if allowed(B_sched + prev + t * (stepped - prev)))
            np.testing.assert_allclose(corr, prev + best * (stepped - prev), atol=STEP_T * 1e-3)
        else:
            np.testing.assert_allclose(corr, stepped, atol=1e-15)


def test_run_log_is_valid_json_whatever_it_is_given(tmp_path):
    path = tmp_path / "log.jsonl"
    log = RunLog(path)
    log.write("row", value=float("inf"), nested={"a": [1.0, float("nan")], "b": (float("-inf"),)})
    log.close()
    assert strict_log(path) == [{"event": "row", "value": None, "nested": {"a": [1.0, None], "b": [None]}}]
