"""Closed loop (docs/closed_loop.md; docs/file-formats.md, points-v1): the points-v1 tracker, its faults, the
correction's limits, and the loop end to end on a simulated rig whose plant is the
quasi-static replay driven by what the instruments received."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.rig.closed_loop import ClosedLoopController, resample_arcs
from mcr_opt.rig.protocols import PointsV1Tracker
from mcr_opt.rig.instrument_sims import Plant, SimulatedRig
from mcr_opt.rig.transport import BadReply
from mcr_opt.rig_conditions import RigCondition
from mcr_opt.replay.chain import replay
from small_solutions import design_of, small_solution
from test_rig_runner import FAST_HZ, LATENCY_SLACK_S, assert_log_complete, assert_switched_off, read_log
from test_rig_runner import write_rig as runner_rig

# the rig runs at 2 Hz; at 10 Hz the judged, corrected row missed its half-period deadline
# in 2 of 20 rows on an idle 2-core machine: 5 Hz leaves it room
RATE_HZ, TIMEOUT_S = 5.0, 0.3
# open-loop runs on the plant compute no correction: the runner tests' 10 Hz (test_rig_runner.FAST_HZ)
OPEN_LOOP_HZ = FAST_HZ


def plant_rig(solution, condition=None, noise_mm=0.2, **kw):
    design, _ = design_of(solution)
    plant = Plant(design, np.eye(3) * 2.0, np.zeros(3), 200, condition or RigCondition())
    return SimulatedRig(plant=plant, tracker_noise_mm=noise_mm, **kw), plant


def write_rig(sim, tmp_path, **kw) -> Path:
    """The runner tests' rig file, at this file's rate and timeout."""
    kw.setdefault("rate_hz", RATE_HZ)
    kw.setdefault("reply_timeout_s", TIMEOUT_S)
    # nearly a period (0.1 s): a loaded machine delays the simulated tracker's answers
    kw.setdefault("tracker_keys", {"answer_budget_s": 0.099 * 10.0 / kw["rate_hz"]})
    return runner_rig(sim, tmp_path, **kw)


def run(sol, rig, log, *extra, sim=None) -> int:
    code = main(["run", str(sol), "--rig", str(rig), "--log", str(log), *extra])
    if sim is not None:
        sim.settle()
    return code


# ----------------------------------------------------------------------------- protocol
class _FakeLink:
    name = "tracker"

    def __init__(self, reply):
        self.reply = reply
        self.sent = []

    def query(self, line):
        self.sent.append(line)
        return self.reply


@pytest.mark.parametrize("reply, ok", [
    ("OK 0", True), ("OK 2 1.0,2.0,3.0 -1,0,1e1", True), ("ERR robot not visible", True),
    ("OK 2 1,2,3", False), ("OK x 1,2,3", False), ("OK 1 1,2", False), ("OK 1 1,2,nan", False),
    ("HELLO", False), ("OK 1 1,2,a", False), ("", False)])
def test_points_v1_replies(reply, ok):
    tracker = PointsV1Tracker(_FakeLink(reply))
    if not ok:
        with pytest.raises(BadReply):
            tracker.read_points()
        return
    points, reason = tracker.read_points()
    assert tracker.link.sent == ["POINTS?"]
    if reply.startswith("ERR"):
        assert points is None and reason == "robot not visible"
    else:
        assert points.shape == (int(reply.split()[1]), 3) and reason is None


def test_tracker_sim_samples_every_mm_in_the_base_frame(tmp_path):
    sol = small_solution(tmp_path)
    design, _ = design_of(sol)
    plant = Plant(design, np.eye(3) * 2.0, np.zeros(3), 200)
    for axis, amps in zip("xyz", (2.0, 0.0, 3.0)):
        plant.current_changed(axis, amps)
    plant.moved(200 * 7)  # 7 mm out (one move: a partial row, fine for the plant)
    pts = plant.points_base_mm()
    assert pts.shape == (7, 3)
    arcs = np.linalg.norm(np.diff(np.vstack([np.zeros(3), pts]), axis=0), axis=1)
    np.testing.assert_allclose(arcs, 1.0, atol=1e-6)  # straight 1 mm segments: chords = arcs
    assert resample_arcs(np.array([[0, 0, 0], [0, 0, 0.0025]]), 1e-3).shape == (2, 3)


# ----------------------------------------------------------------------------- faults
def test_closed_loop_needs_a_tracker(tmp_path, capsys):
    sol = small_solution(tmp_path)
    with SimulatedRig() as sim:
        assert run(sol, write_rig(sim, tmp_path), tmp_path / "run.jsonl", "--closed-loop", sim=sim) == 2
        assert all(not inst.commands() for inst in sim.instruments.values())
    err = capsys.readouterr().err
    assert "tracker" in err and "--closed-loop" in err


@pytest.mark.parametrize("kind", ["silent", "err_twice"])
def test_tracker_fault_stops_the_run(tmp_path, kind):
    sol = small_solution(tmp_path)
    sim, plant = plant_rig(sol)
    with sim:
        if kind == "silent":
            sim.tracker.inject("silent", match="POINTS?", after=6)  # probe + 5 rows answered
        else:
            real = sim.tracker.responder.respond
            count = {"n": 0}

            def respond(line):
                count["n"] += 1
                # one ERR alone is tolerated (row 2), two in a row are a fault (rows 5, 6)
                return "ERR lost the robot" if count["n"] in (3, 6, 7) else real(line)

            sim.tracker.responder.respond = respond
        log = tmp_path / "run.jsonl"
        assert run(sol, write_rig(sim, tmp_path), log, "--closed-loop", sim=sim) == 1
        entries = read_log(log)
        end = assert_log_complete(entries, 5)
        assert end["outcome"] == "fault" and end["row_in_progress"] == 5
        rows = [e for e in entries if e["event"] == "row"]
        if kind == "silent":
            assert "DeviceTimeout" in end["reason"] and "POINTS?" in end["reason"]
            fault_at = sim.tracker.times("POINTS?")[6]
        else:
            assert "ERR twice" in end["reason"]
            assert rows[1]["measured_points_mm"] is None  # the single ERR, logged as such
            fault_at = sim.tracker.times("POINTS?")[6]
        assert_switched_off(sim)
        off = max(inst.times("OUTP OFF")[-1] for inst in sim.supplies.values())
        assert off - fault_at < 1 / RATE_HZ + TIMEOUT_S + LATENCY_SLACK_S


# ----------------------------------------------------------------------------- limits
def test_correction_never_exceeds_the_coil_limits(tmp_path):
    """A plant with a large stray field asks for large corrections; with tight current
    limits every current the supplies received is within them, and every row says which
    limit acted."""
    sol = small_solution(tmp_path)
    sim, plant = plant_rig(sol, RigCondition(field_offset_T=(0.0, 2e-3, -3e-3)))
    with sim:
        log = tmp_path / "run.jsonl"
        # 4 A at 2 mT/A is 8 mT: the schedule (<= 7.8 mT per axis) fits, its corrections do not
        assert run(sol, write_rig(sim, tmp_path, max_current_A=4.0), log, "--closed-loop", sim=sim) == 0
        for inst in sim.supplies.values():
            amps = [float(c.split()[1]) for c in inst.commands() if c.startswith("CURR ")]
            assert max(abs(a) for a in amps) <= 4.0
        rows = [e for e in read_log(log) if e["event"] == "row"]
        # a loaded machine may make a row's correction late: that row goes out open loop, says
        # so, and is not a correction beyond the limits; the others are corrected
        late = [e for e in rows if "late" in e["closed_loop"]["status"]]
        assert all(e["closed_loop"]["status"] == "corrected" for e in rows if e not in late)
        assert len(late) <= len(rows) // 4
        assert any("current" in e["closed_loop"]["limited"] for e in rows)
        steps = np.diff([e["closed_loop"]["correction_T"] for e in rows], axis=0)
        assert np.max(np.abs(steps)) <= 2e-3 + 1e-12  # the per-row limit of the correction
        sched = np.array([r["field_T"] for r in json.loads(sol.read_text())["schedule"]])
        sent = np.array([e["field_T"] for e in rows]) - sched  # what really went out
        assert np.max(np.abs(np.diff(np.vstack([np.zeros(3), sent]), axis=0))) <= 2e-3 + 1e-12


def test_controller_respects_limits_on_every_row(tmp_path):
    """The controller alone, fed measurements far from its model: every proposal is
    within the per-axis field limit and accepted by the current check."""
    sol = small_solution(tmp_path)
    design, loaded = design_of(sol)
    limit = np.array([0.007, 0.001, 0.007])
    allowed = lambda B: bool(np.all(np.abs(B) <= limit + 1e-15) and abs(B[0] + B[2]) <= 0.0135)  # the schedule passes (the door check)
    ctl = ClosedLoopController(design, loaded.schedule, max_field_T=limit, allowed=allowed)
    rng = np.random.default_rng(3)
    for r, (s, B) in enumerate(loaded.schedule):
        n = int(np.floor(ctl.insertion * 1e3 + 1e-9))
        y = np.column_stack([rng.normal(0, 3, n), rng.normal(0, 3, n), np.arange(1, n + 1)])
        c = ctl.step(r, y)
        assert np.all(np.abs(c.field_T) <= limit + 1e-15) and allowed(c.field_T)
        ctl.sent(r, c.field_T)


def test_late_correction_goes_out_open_loop(tmp_path, monkeypatch):
    """A correction later than its deadline is dropped: that row goes out open loop (the
    last correction one row-limit step toward the schedule), and the next row corrects."""
    sol = small_solution(tmp_path)
    real = ClosedLoopController.step

    def slow(self, r, y):
        out = real(self, r, y)
        if r == 3:
            time.sleep(0.6 / RATE_HZ)  # past the deadline of half a period
        return out

    monkeypatch.setattr(ClosedLoopController, "step", slow)
    sim, plant = plant_rig(sol, RigCondition(field_offset_T=(0.0, 1e-3, 0.0)))
    with sim:
        log = tmp_path / "run.jsonl"
        assert run(sol, write_rig(sim, tmp_path), log, "--closed-loop", sim=sim) == 0
    entries = read_log(log)
    rows = [e for e in entries if e["event"] == "row"]
    sched = np.array([r["field_T"] for r in json.loads(sol.read_text())["schedule"]])
    assert rows[3]["closed_loop"]["status"].startswith("open loop (late")
    corr = np.array([e["field_T"] for e in rows]) - sched
    expected = corr[2] - np.clip(corr[2], -2e-3, 2e-3)  # one step toward the schedule
    np.testing.assert_allclose(corr[3], expected, atol=1e-12)
    assert rows[4]["closed_loop"]["status"] == "corrected" and rows[4]["field_T"] != list(sched[4])
    assert entries[-1]["closed_loop"] == {"closed_loop_rows": 19, "open_loop_rows": 1,
                                          "open_loop_by_kind": {"late": 1}}


# ----------------------------------------------------------------------------- end to end
def _mean_error(plant, sol_path):
    """Mean distance [mm] of the plant's shape after every row from the design's nominal
    shape there (the small test robot's 'path' is its nominal replay)."""
    design, loaded = design_of(sol_path)
    nominal = replay(design, loaded.schedule, 10).frames
    frames = plant.frames[1:]  # the first move is the runner's G0 A0 probe
    assert len(frames) == len(nominal)
    return 1e3 * float(np.mean([np.mean(np.linalg.norm(a.points_m - b.points_m, axis=1))
                                for a, b in zip(frames, nominal)]))


@pytest.mark.parametrize("condition", [RigCondition(), RigCondition(field_offset_T=(0.0, 1e-3, 0.0),
                                                                    stiffness_scale=1.1)])
def test_closed_loop_end_to_end(tmp_path, condition):
    """Open against closed loop on the same plant: every row's log holds the measured
    points, the fit error, the correction and the compute time; closed loop is no worse
    than open loop without plant error, and better with a stray field and stiffer robot."""
    sol = small_solution(tmp_path)
    errors = {}
    for closed in (False, True):
        sim, plant = plant_rig(sol, condition)
        with sim:
            log = tmp_path / f"run-{closed}.jsonl"
            extra = ("--closed-loop",) if closed else ()
            rig = write_rig(sim, tmp_path, rate_hz=RATE_HZ if closed else OPEN_LOOP_HZ)
            assert run(sol, rig, log, *extra, sim=sim) == 0
        errors[closed] = _mean_error(plant, sol)
        rows = [e for e in read_log(log) if e["event"] == "row"]
        assert len(rows) == 20
        assert rows[0]["measured_points_mm"] == [] and len(rows[10]["measured_points_mm"]) == 10
        if closed:
            for e in rows:
                cl = e["closed_loop"]
                assert {"fit_error_mm", "correction_T", "compute_s", "status", "scheduled_field_T"} <= set(cl)
                assert cl["compute_s"] < 0.5 / RATE_HZ or "late" in cl["status"]  # "open loop (late: ...)"
            assert np.median([e["closed_loop"]["fit_error_mm"] for e in rows[5:]]) < 0.6  # ~noise
            offset = rows[-1]["closed_loop"]["offset_estimate_mT"]
            if condition.field_offset_T[1]:
                assert offset[1] == pytest.approx(1.0, abs=0.4)  # the stray field, estimated
    if condition.is_nominal:
        assert errors[True] <= errors[False] + 0.1
    else:
        assert errors[True] < 0.5 * errors[False], errors


def test_retraction_on_the_plant_follows_the_replay(tmp_path):
    """`run --retract` on the simulated plant (open loop, tracker read and logged): the
    plant's robot after every retraction row is the retraction replay's
    (mcr_opt.replay.retraction), the tracker's centreline shortens with it, and the
    run ends with the robot back in its sleeve and the coils off."""
    from mcr_opt.replay.retraction import retract, reversed_schedule

    sol = small_solution(tmp_path)
    doc = json.loads(sol.read_text())
    back = reversed_schedule([(r["insertion_m"], np.array(r["field_T"])) for r in doc["schedule"]])
    doc["retraction"] = {"version": 1, "schedule": [{"insertion_m": s, "field_T": b.tolist()} for s, b in back]}
    sol.write_text(json.dumps(doc))
    sim, plant = plant_rig(sol, noise_mm=0.0)
    with sim:
        log = tmp_path / "run.jsonl"
        assert run(sol, write_rig(sim, tmp_path, rate_hz=OPEN_LOOP_HZ), log, "--retract", sim=sim) == 0
        assert_switched_off(sim)
    design, loaded = design_of(sol)
    expected = retract(design, loaded.schedule, loaded.retraction_schedule, 10).result.frames
    got = plant.frames[1 + len(loaded.schedule):]  # after the probe and the insertion
    assert len(got) == len(expected) == 20
    for a, b in zip(got, expected):
        assert a.insertion_m == pytest.approx(b.insertion_m, abs=1e-12)
        np.testing.assert_allclose(a.points_m, b.points_m, atol=1e-6)  # 1 um: the supplies' 0.1 mA
    assert plant.insertion_m == 0.0 and not plant.errors
    rows = [e for e in read_log(log) if e["event"] == "row"]
    # each row reads the tracker before it acts: the centreline 1 mm shorter every row
    assert [len(e["measured_points_mm"]) for e in rows[20:]] == list(range(20, 0, -1))
