"""The insertion point as a rig error (docs/robustness.md) and the closed loop that finds
it (docs/closed_loop.md): the condition's placement against the replay's rotation
symmetry, the [robust] classes and flags, the estimator's Jacobians against finite
differences, and the loop on a small robot."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.errors import InputError
from mcr_opt.rig.base_pose import BasePose, rotation_vector_matrix
from mcr_opt.rig.closed_loop import ClosedLoopController, resample_arcs
from mcr_opt.rig.replan import PlanTwin, path_targets, replan
from mcr_opt.rig.simulator_command import make_plant
from mcr_opt.rig_conditions import (ERROR_CLASSES, RigCondition, base_pose_angles, base_pose_matrix,
                                robust_spec_from_json, robust_spec_from_sizes)
from mcr_opt.robustness.evaluate import replay_condition
from mcr_opt.replay.chain import ChainDesign, Replayer, path_errors, replay
from small_solutions import ROWS, design, solution_doc

OFF = RigCondition(label="off", base_offset_m=(1e-3, -0.5e-3, 0.2e-3), base_rotation_rad=(0.02, 0.05, -0.03))


# ----------------------------------------------------------------------------- the condition
def test_angles_invert_the_matrix_and_the_matrix_is_x_then_y_then_z():
    a = np.array([0.1, -0.2, 0.3])
    R = base_pose_matrix(a)
    np.testing.assert_allclose(base_pose_angles(R), a, atol=1e-12)
    c, s = np.cos, np.sin
    rx = np.array([[1, 0, 0], [0, c(a[0]), -s(a[0])], [0, s(a[0]), c(a[0])]])
    ry = np.array([[c(a[1]), 0, s(a[1])], [0, 1, 0], [-s(a[1]), 0, c(a[1])]])
    rz = np.array([[c(a[2]), -s(a[2]), 0], [s(a[2]), c(a[2]), 0], [0, 0, 1]])
    np.testing.assert_allclose(R, rz @ ry @ rx, atol=1e-15)


def test_a_placed_robot_is_the_nominal_one_in_the_turned_field_moved_rigidly():
    """Rotation symmetry of a homogeneous field: a robot whose base is turned by R_err and
    moved by o, in the field B, has the shape of the nominal robot in R_err^T B, turned
    by R_err about the insertion point and moved by o. The replay of the placed design
    must show exactly that (an independent property, not the same code path)."""
    d = design()
    placed, rest = OFF.placed(d)
    assert rest.is_nominal and not rest.has_base_pose
    R = base_pose_matrix(OFF.base_rotation_rad)
    turned = [(s, R.T @ np.asarray(B)) for s, B in ROWS]
    a = replay(placed, ROWS, 5, condition=rest)
    b = replay(d, turned, 5)
    for fa, fb in zip(a.frames, b.frames):
        np.testing.assert_allclose(fa.points_m, np.asarray(OFF.base_offset_m) + fb.points_m @ R.T, atol=1e-9)
        np.testing.assert_allclose(fa.joint_angles_rad, fb.joint_angles_rad, atol=1e-8)


def test_placing_twice_is_placing_once():
    """The pair ``placed`` returns carries no base pose, so a replay that applied the
    condition's base pose itself would not apply it twice."""
    placed, rest = OFF.placed(design())
    again, _ = rest.placed(placed)
    np.testing.assert_array_equal(again.base_origin_m, placed.base_origin_m)
    np.testing.assert_array_equal(again.base_rotation, placed.base_rotation)


def test_json_round_trip_and_old_files_read_as_nominal_base():
    assert RigCondition.from_json(json.loads(json.dumps(OFF.to_json()))) == OFF
    old = {k: v for k, v in OFF.to_json().items() if not k.startswith("base_")}
    assert not RigCondition.from_json(old).has_base_pose


# ----------------------------------------------------------------------------- [robust] classes
def test_classes_scenarios_and_draws():
    spec = robust_spec_from_sizes({"base_offset_mm": 1.0, "base_rotation_deg": 3.0})
    scen = spec.scenarios(include_nominal=False)
    assert len(scen) == 12
    offsets = np.array([c.base_offset_m for c in scen[:6]])
    np.testing.assert_allclose(np.sort(np.abs(offsets).sum(axis=1)), 1e-3)
    angles = np.array([c.base_rotation_rad for c in scen[6:]])
    np.testing.assert_allclose(np.abs(angles).sum(axis=1), math.radians(3.0))
    draws = spec.draws(200, seed=3)
    assert all(np.max(np.abs(c.base_offset_m)) <= 1e-3 and np.max(np.abs(c.base_rotation_rad)) <= math.radians(3)
               for c in draws)
    assert len({c.base_offset_m for c in draws}) == 200
    # a solution listing only its scenarios gives back the same classes
    got, _ = robust_spec_from_json({"scenarios": [c.to_json() for c in scen]})
    assert {c.key: c.size for c in got.classes} == {"base_offset_mm": 1.0, "base_rotation_deg": 3.0}


@pytest.mark.parametrize("key, value", [("base_offset_mm", 11.0), ("base_rotation_deg", -1.0),
                                        ("base_rotation_deg", 25.0)])
def test_out_of_range_sizes_name_the_key(key, value):
    assert key in ERROR_CLASSES
    with pytest.raises(InputError) as exc:
        robust_spec_from_sizes({key: value}, "p.toml")
    assert exc.value.key == f"robust.{key}" and exc.value.file == "p.toml"


def test_robustness_replay_moves_the_robot_not_the_path():
    """Straight robot, no field: an insertion point 1 mm off across the insertion is
    1 mm of error at every link end; turned by 3 deg, the error grows with the arc."""
    d = design()
    path = np.array([[0, 0, 0], [0, 0, 0.01], [0, 0, 0.02]])
    rows = [(1e-3 * i, [0.0, 0.0, 0.0]) for i in range(1, 21)]
    shifted = replay_condition(d, rows, path, RigCondition(base_offset_m=(1e-3, 0, 0)), 5)
    np.testing.assert_allclose(shifted.step_errors_mm, [1.0, 1.0], atol=1e-9)
    turned = replay_condition(d, rows, path, RigCondition(base_rotation_rad=(0, math.radians(3), 0)), 5)
    chord = lambda r: 2 * r * math.sin(math.radians(1.5))  # noqa: E731
    np.testing.assert_allclose(turned.step_errors_mm, [chord(10), (chord(10) + chord(20)) / 2], atol=1e-9)


# ----------------------------------------------------------------------------- flags
def test_simulate_flags_are_the_condition(tmp_path, capsys):
    sol = tmp_path / "sol.json"
    sol.write_text(json.dumps(solution_doc()))
    out = tmp_path / "sim.json"
    assert main(["simulate", str(sol), "-o", str(out), "--segments-per-link", "5", "--base-offset-mm", "1", "-0.5",
                 "0.2", "--base-rotation-deg", *(str(math.degrees(a)) for a in OFF.base_rotation_rad)]) == 0
    doc = json.loads(out.read_text())
    got = RigCondition.from_json(doc["rig_condition"])
    np.testing.assert_allclose(got.base_offset_m, OFF.base_offset_m, atol=1e-15)
    np.testing.assert_allclose(got.base_rotation_rad, OFF.base_rotation_rad, atol=1e-15)
    placed, rest = OFF.placed(design())
    direct = replay(placed, ROWS, 5, condition=rest)
    np.testing.assert_allclose(doc["frames"][-1]["points_m"], direct.frames[-1].points_m, atol=1e-12)


@pytest.mark.parametrize("flag, values", [("--base-offset-mm", ["11", "0", "0"]),
                                          ("--base-rotation-deg", ["0", "nan", "0"])])
def test_simulate_refuses_a_bad_base_pose(tmp_path, capsys, flag, values):
    sol = tmp_path / "sol.json"
    sol.write_text(json.dumps(solution_doc()))
    assert main(["simulate", str(sol), "-o", str(tmp_path / "sim.json"), flag, *values]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag in err[0]
    assert not (tmp_path / "sim.json").exists()


def test_rig_sim_plant_enters_off_and_the_tracker_reports_in_the_nominal_frame(tmp_path):
    sol = tmp_path / "sol.json"
    sol.write_text(json.dumps(solution_doc()))
    args = argparse.Namespace(plant=str(sol), plant_field_offset_mT=(0, 0, 0), plant_gain=1.0,
                              plant_stiffness_scale=1.0, plant_misalignment_deg=0.0, tracker_noise_mm=0.0,
                              plant_base_offset_mm=(1.0, 0.0, 0.0), plant_base_rotation_deg=(0.0, 3.0, 0.0))
    plant = make_plant(args)
    plant.moved(5 * 200)  # 5 mm out, no current: straight
    pts = plant.points_base_mm()
    u = np.array([math.sin(math.radians(3)), 0.0, math.cos(math.radians(3))])
    np.testing.assert_allclose(pts, np.array([1.0, 0.0, 0.0]) + np.outer(np.arange(1, 6), u), atol=1e-9)
    args.plant_base_offset_mm = (0.0, 0.0, 12.0)
    with pytest.raises(InputError) as exc:
        make_plant(args)
    assert exc.value.key == "--plant-base-offset-mm"


# ----------------------------------------------------------------------------- estimator pieces
def test_rigid_and_field_jacobians_against_finite_differences():
    rng = np.random.default_rng(1)
    pose = BasePose(rng.normal(0, 1e-3, 3), base_pose_matrix(rng.normal(0, 0.05, 3)))
    p = rng.normal(0, 0.01, (4, 3))
    J = pose.rigid_jacobian(p)
    h = 1e-7
    for i in range(6):
        dp, dw = np.zeros(3), np.zeros(3)
        (dp if i < 3 else dw)[i % 3] = h
        plus, minus = pose.copy(), pose.copy()
        plus.update(dp, dw)
        minus.update(-dp, -dw)
        fd = (plus.to_nominal(p) - minus.to_nominal(p)).reshape(-1) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd, atol=1e-7)
    B = np.array([3e-3, -1e-3, 2e-3])
    b0 = pose.field_in_base(B)
    for i in range(3):
        w = np.zeros(3)
        w[i] = h
        fd = (BasePose(rotation=pose.rotation @ rotation_vector_matrix(w)).field_in_base(B)
              - BasePose(rotation=pose.rotation @ rotation_vector_matrix(-w)).field_in_base(B)) / (2 * h)
        np.testing.assert_allclose(BasePose.field_jacobian(b0)[:, i], fd, atol=1e-9)


# ----------------------------------------------------------------------------- the loop
def _closed_loop(sol_path, condition, noise_mm=0.2, seed=0, **kw):
    """The rig's order in one process: measure, correct, set the field and advance."""
    from mcr_opt.solution import load_solution

    sol = load_solution(sol_path)
    d = ChainDesign(sol.link_length_m, sol.joint_stiffness, sol.moments_body_Am2, sol.base_rotation,
                    sol.base_origin_m)
    placed, rest = condition.placed(d)
    plant = Replayer(placed, 10, condition=rest)
    ctl = ClosedLoopController(d, sol.schedule, max_field_T=0.03, path_points_m=sol.path_points_m,
                               replan_mode="sync", **kw)
    rng = np.random.default_rng(seed)
    frames, logs, frame = [], [], None
    for r, (s, _) in enumerate(sol.schedule):
        pts = np.zeros((0, 3))
        if frame is not None and frame.insertion_m > 0:
            pts = resample_arcs(frame.points_m, 1e-3, frame.insertion_m) * 1e3
            pts = pts + rng.normal(0.0, noise_mm, pts.shape)
        c = ctl.step(r, pts)
        frame = plant.row(s, c.field_T)
        ctl.sent(r, c.field_T)
        frames.append(frame)
        logs.append(c.to_log())
    return path_errors(frames, d, 10, sol.path_points_m)[1], logs, ctl


def _bent_solution(tmp_path: Path) -> Path:
    """The simulate tests' 2-link robot, 20 rows, a path its own nominal replay follows."""
    doc = solution_doc()
    nominal = replay(design(), ROWS, 10)
    doc["path"]["link_points_m"] = [[0, 0, 0], nominal.frames[9].points_m[10].tolist(),
                                    nominal.frames[19].points_m[20].tolist()]
    path = tmp_path / "bent.json"
    path.write_text(json.dumps(doc))
    return path


def test_loop_finds_the_insertion_point_and_logs_it(tmp_path):
    sol = _bent_solution(tmp_path)
    truth = RigCondition(base_offset_m=(1e-3, 0, 0), base_rotation_rad=(0, math.radians(3), 0))
    _, logs, _ = _closed_loop(sol, truth, replan_every_rows=100)
    last = logs[-1]
    np.testing.assert_allclose(last["base_offset_estimate_mm"][:2], [1.0, 0.0], atol=0.25)
    assert abs(last["base_rotation_estimate_deg"][1] - 3.0) < 1.5
    # the uncertainty shrinks as the robot comes out, and brackets the error
    assert logs[3]["base_offset_sigma_mm"][0] > last["base_offset_sigma_mm"][0]
    assert abs(last["base_offset_estimate_mm"][0] - 1.0) < 5 * last["base_offset_sigma_mm"][0] + 0.1


def test_replan_from_the_found_pose_beats_the_schedule(tmp_path):
    sol = _bent_solution(tmp_path)
    truth = RigCondition(base_offset_m=(1e-3, 0, 0), base_rotation_rad=(0, math.radians(3), 0))
    d = design()
    placed, rest = truth.placed(d)
    open_loop = replay(placed, ROWS, 10, json.loads(sol.read_text())["path"]["link_points_m"], condition=rest)
    closed, logs, ctl = _closed_loop(sol, truth, noise_mm=0.05)
    assert ctl.plans, "a plan was made once the pose was known"
    assert any("replan_adopted_at_row" in entry for entry in logs)
    assert closed < 0.7 * open_loop.mean_spatial_error_mm


def test_no_plan_where_the_robot_enters_where_the_design_says(tmp_path):
    _, logs, ctl = _closed_loop(_bent_solution(tmp_path), RigCondition(), noise_mm=0.05)
    assert not ctl.plans and all(entry["planned_correction_T"] == [0.0, 0.0, 0.0] for entry in logs)


def test_plan_predictions_are_the_plant_under_the_planned_fields(tmp_path):
    """With the estimates exact, the twin's predicted shapes under a plan are what an
    independent replay (field sub-steps, the rig's order) of the planned fields gives."""
    d = design()
    placed, rest = OFF.placed(d)
    ctl = ClosedLoopController(d, ROWS, max_field_T=0.03)
    pose = BasePose(OFF.base_offset_m, base_pose_matrix(OFF.base_rotation_rad))
    twin = PlanTwin(ctl.twin, np.eye(3), pose, np.array([0.0, 0.0, 0.0, 1.0]), 1e-3)
    path = np.array([[0, 0, 0], [0.002, 0, 0.0098], [0.006, 0, 0.0188]])
    insertions = [s for s, _ in ROWS]
    plan = replan(twin, np.zeros((0, 3)), 0.0, 0, insertions, np.array([B for _, B in ROWS]),
                  path_targets(path, L_LINK, insertions), link_length=L_LINK, max_field_T=0.03, margin=0.0)
    assert plan is not None and plan.cost_after_mm < plan.cost_before_mm
    plant = Replayer(placed, 10, condition=rest)
    for j, (s, B) in enumerate(ROWS):
        frame = plant.row(s, np.asarray(B) + plan.corrections_T[j])
        seen = resample_arcs(frame.points_m, 1e-3, s)
        np.testing.assert_allclose(plan.predicted[j], seen, atol=2e-6)


L_LINK = 10e-3


def test_the_filters_pose_jacobian_is_the_twins_response():
    """d(seen points)/d(base pose) of the controller's twin (the rigid move and the turned
    field it then feels) against re-settling the twin at a moved and turned pose."""
    d = design()
    ctl = ClosedLoopController(d, ROWS, max_field_T=0.03)
    ctl.pose = BasePose([0.5e-3, 0.0, 0.0], base_pose_matrix([0.01, 0.04, -0.02]))
    B = np.array([3e-3, 1e-3, 2e-3])
    q, _ = ctl._settle(np.zeros((0, 3)), 0.015, B)
    _, _, _, J = ctl._sensitivities(q, 0.015, B, with_pose=True)
    h = 1e-6
    for i in range(6):
        dp, dw = np.zeros(3), np.zeros(3)
        (dp if i < 3 else dw)[i % 3] = h
        seen = []
        for sign in (1, -1):
            saved = ctl.pose.copy()
            ctl.pose.update(sign * dp, sign * dw)
            q_s, _ = ctl._settle(q, 0.015, B)
            seen.append(ctl._points(q_s, 0.015)[1])
            ctl.pose = saved
        fd = (seen[0] - seen[1]).reshape(-1) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd, atol=2e-5 * max(1.0, np.max(np.abs(fd))))


def test_a_failed_plan_is_logged_and_the_loop_goes_on(tmp_path, monkeypatch):
    import mcr_opt.rig.closed_loop as cl

    def broken(*args, **kwargs):
        raise KeyError("planner broke")

    monkeypatch.setattr(cl, "replan", broken)
    truth = RigCondition(base_offset_m=(1e-3, 0, 0), base_rotation_rad=(0, math.radians(3), 0))
    _, logs, ctl = _closed_loop(_bent_solution(tmp_path), truth, noise_mm=0.05)
    assert any("planner broke" in entry.get("replan_error", "") for entry in logs)
    assert not ctl.plans and len(logs) == len(ROWS)
