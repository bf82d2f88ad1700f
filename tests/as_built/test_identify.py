"""Identification of the robot as built (docs/as_built.md): the model's sensitivities
against central differences, a seeded robot recovered within its reported intervals, and
``run --observe`` then ``identify`` end to end on the simulated rig, with every bad input
refused by name and nothing written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from mcr_opt.arcs import resample_arcs
from mcr_opt.as_built.document import load_as_built
from mcr_opt.as_built.identify import identify
from mcr_opt.as_built.observations import Observation, Run
from mcr_opt.as_built.robot_model import AsBuiltModel
from mcr_opt.cli import main
from mcr_opt.errors import InputError
from mcr_opt.replay.chain import Replayer
from mcr_opt.rig.instrument_sims import Plant, SimulatedRig
from mcr_opt.rig_conditions import RigCondition
from small_solutions import ROWS, design, small_solution

PANCREATIC = Path(__file__).resolve().parents[1] / "reference" / "pancreatic_duct.solution.json"
AS_BUILT = RigCondition(magnetization_turn_rad=float(np.radians(5.0)), magnetization_scale=0.10,
                        magnetization_seed=5, field_offset_T=(2e-4, -1e-4, 1e-4))


def synthetic_run(d, rows, condition, noise_mm, seed=0) -> Run:
    """The frames a tracker of noise ``noise_mm`` sees of ``condition``'s robot, row by row
    (the replay itself as the plant: what the rig's plant does, without the terminals)."""
    rep = Replayer(d, 10, condition=condition)
    rng = np.random.default_rng(seed)
    R0, origin = np.asarray(d.base_rotation), np.asarray(d.base_origin_m)
    commands, observations = [], []
    for r, (s, B) in enumerate(rows, start=1):
        frame = rep.row(s, B)
        commands.append((s, np.asarray(B, dtype=float)))
        pts = resample_arcs((frame.points_m - origin) @ R0, 1e-3, frame.insertion_m) / 1e-3
        if len(pts):
            observations.append(Observation(r, s, pts + rng.normal(0.0, noise_mm, pts.shape), f"row {r}"))
    return Run("synthetic", tuple(commands), tuple(observations), (), {})


def test_sensitivities_match_central_differences():
    d = design()
    model = AsBuiltModel(d)
    run = synthetic_run(d, ROWS, AS_BUILT, 0.0)
    theta = np.random.default_rng(2).normal(0.0, 0.05, model.n_params)
    pred = model.predict(theta, run)
    J = np.concatenate([j.reshape(-1, model.n_params) for j in pred.jacobians])
    h = 1e-6
    for p in range(model.n_params):
        step = np.zeros(model.n_params)
        step[p] = h
        plus = np.concatenate([x.ravel() for x in model.predict(theta + step, run, jacobian=False).points_mm])
        minus = np.concatenate([x.ravel() for x in model.predict(theta - step, run, jacobian=False).points_mm])
        fd = (plus - minus) / (2 * h)
        assert np.allclose(J[:, p], fd, rtol=1e-4, atol=1e-6 * max(1.0, np.abs(fd).max())), model.names()[p]
    # and the parameters of given moments are the inverse of the moments of parameters
    assert np.allclose(model.theta_of(model.moments(theta)[0], model.split(theta)[2]), theta, atol=1e-12)


def pancreatic():
    """The shipped pancreatic design: its fields bend the robot enough to tell its links apart."""
    from mcr_opt.replay.chain import design_from_solution
    from mcr_opt.solution import load_solution

    return design_from_solution(load_solution(PANCREATIC))[:2]


def test_a_seeded_robot_is_recovered_within_its_intervals():
    d, rows = pancreatic()
    model = AsBuiltModel(d)
    truth = model.theta_of(AS_BUILT.placed(d)[0].moments_body_Am2, np.asarray(AS_BUILT.field_offset_T) * 1e3)
    result = identify(d, [synthetic_run(d, rows, AS_BUILT, 0.1, seed=1)], noise_mm=0.1)
    z = (result.theta - truth) / result.sigma
    assert np.mean(np.abs(z) <= 2.0) >= 0.85, z  # 2-sigma intervals cover the truth
    assert abs(result.fit_rms_mm - 0.1 * np.sqrt(3)) < 0.03  # the noise, no more
    assert not result.held_by_prior()
    # the design itself (the prior's centre) is many sigmas from this robot: the data moved it
    assert np.max(np.abs(truth / result.sigma)) > 5


def observed_log(tmp_path, sol, condition=AS_BUILT, noise_mm=0.05):
    """``mcr-opt run --observe`` of ``sol`` on a simulated rig whose plant is ``condition``'s robot."""
    from mcr_opt.replay.chain import design_from_solution
    from mcr_opt.solution import load_solution

    d = design_from_solution(load_solution(sol))[0]
    plant = Plant(d, np.eye(3) * 2.0, np.zeros(3), 200, condition)
    log = tmp_path / "run.jsonl"
    with SimulatedRig(plant=plant, tracker_noise_mm=noise_mm) as sim:
        rig = tmp_path / "rig.toml"
        # 5 Hz: a row may be one period late before the run stops, 0.2 s holds on a loaded machine
        rig.write_text(sim.rig_toml(rate_hz=5.0, reply_timeout_s=1.0))
        assert main(["run", str(sol), "--rig", str(rig), "--log", str(log), "--observe"]) == 0
        sim.settle()
    return log


@pytest.fixture(scope="module")
def observed(tmp_path_factory):
    folder = tmp_path_factory.mktemp("observe")
    sol = folder / "solution.json"
    shutil.copy(PANCREATIC, sol)
    return folder, sol, observed_log(folder, sol, noise_mm=0.1)


def test_observe_then_identify_on_the_simulated_rig(observed):
    folder, sol, log = observed
    entries = [json.loads(line) for line in log.read_text().splitlines()]
    start = entries[0]
    assert start["event"] == "start" and start["observe"] and start["robot"]["n_links"] == 5
    rows = [e for e in entries if e["event"] == "row"]
    assert len(rows) == 50 and all("measured_points_mm" in e for e in rows)
    assert [e["event"] for e in entries[-2:]] == ["final_reading", "end"]
    assert len(entries[-2]["measured_points_mm"]) == 50  # the full insertion seen after the last row
    # open loop: the fields sent are the schedule's
    sched = json.loads(sol.read_text())["schedule"]
    assert all(np.allclose(e["field_T"], r["field_T"]) for e, r in zip(rows, sched))
    out = folder / "asbuilt.toml"
    assert main(["identify", str(log), "--solution", str(sol), "-o", str(out), "--noise-mm", "0.1"]) == 0
    found = load_as_built(out, n_links=5)
    from mcr_opt.replay.chain import design_from_solution
    from mcr_opt.solution import load_solution

    truth = AS_BUILT.placed(design_from_solution(load_solution(sol))[0])[0].moments_body_Am2
    est = found.magnetization_Am2
    cos = np.sum(est * truth, axis=1) / np.linalg.norm(est, axis=1) / np.linalg.norm(truth, axis=1)
    turned = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    assert np.all(turned <= 2.0), turned  # every link's direction within 2 deg of the truth ...
    assert np.all(turned <= 3.0 * found.magnetization_sigma_deg), (turned, found.magnetization_sigma_deg)
    ratio = np.linalg.norm(est, axis=1) / np.linalg.norm(truth, axis=1)
    assert np.all(np.abs(ratio - 1) <= 0.05), ratio  # ... and its moment/stiffness ratio within 5 %
    assert found.stiffness_scale == 1.0 and "stiffness_scale is fixed at 1" in found.identifiable["gauge"]
    assert found.covariance.shape == (18, 18) and len(found.parameters) == 18


def _bad_log(folder, log, change):
    lines = log.read_text().splitlines()
    bad = folder / "bad.jsonl"
    bad.write_text("\n".join(change(lines)) + "\n")
    return bad


def _edit_row(lines, edit):
    out = []
    done = False
    for line in lines:
        entry = json.loads(line)
        if entry["event"] == "row" and entry["row"] == 25 and not done:
            edit(entry)
            done = True
            line = json.dumps(entry)
        out.append(line)
    return out


BAD_LOGS = {
    "truncated": (lambda lines: lines[:-3], "no end line"),
    "other link length": (lambda lines: [lines[0].replace('"link_length_m": 0.01', '"link_length_m": 0.02')]
                          + lines[1:], "robot.link_length_m"),
    "field not numbers": (lambda lines: _edit_row(lines, lambda e: e.__setitem__("field_T", ["a", "b", "c"])),
                          "field_T: must be three finite numbers"),
    "field of a tesla": (lambda lines: _edit_row(lines, lambda e: e.__setitem__("field_T", [2.0, 0.0, 0.0])),
                         "beyond"),
    "insertion a bool": (lambda lines: _edit_row(lines, lambda e: e.__setitem__("insertion_m", True)),
                         "insertion_m: must be a finite number"),
    "insertion beyond": (lambda lines: _edit_row(lines, lambda e: e.__setitem__("insertion_m", 1.0)),
                         "beyond the robot's"),
    "not JSON": (lambda lines: lines[:4] + [lines[4][:40]] + lines[5:], "is not JSON"),
    "no points": (lambda lines: _edit_row(lines, lambda e: e.pop("measured_points_mm")), "measured_points_mm"),
    "NaN points": (lambda lines: _edit_row(lines, lambda e: e.__setitem__("measured_points_mm", [[float("nan")] * 3] * 4)),
                   "not finite"),
    "another robot": (lambda lines: [lines[0].replace('"sha256": "', '"sha256": "0')] + lines[1:], "another robot"),
}


@pytest.mark.parametrize("name", list(BAD_LOGS))
def test_bad_logs_exit_2_naming_the_file_and_key_and_write_nothing(observed, capsys, name):
    folder, sol, log = observed
    change, words = BAD_LOGS[name]
    bad = _bad_log(folder, log, change)
    out = folder / f"never-{name.replace(' ', '-')}.toml"
    assert main(["identify", str(bad), "--solution", str(sol), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.jsonl" in err[0] and words in err[0], err
    assert not out.exists()


def test_a_log_without_frames_and_a_wrong_link_count_are_refused(observed, capsys):
    folder, sol, log = observed
    blind = _bad_log(folder, log, lambda lines: [line for line in lines if '"final_reading"' not in line])
    lines = [json.loads(line) for line in blind.read_text().splitlines()]
    for e in lines:
        if e["event"] == "row":
            e["measured_points_mm"] = None
    blind.write_text("\n".join(json.dumps(e) for e in lines) + "\n")
    assert main(["identify", str(blind), "--solution", str(sol), "-o", str(folder / "x.toml")]) == 2
    assert "no row holds a usable frame" in capsys.readouterr().err
    out = folder / "asbuilt.toml"
    if out.exists():
        with pytest.raises(InputError, match=r"as_built\.magnetization_Am2: has 5 links; the problem's robot has 4"):
            load_as_built(out, n_links=4)


def test_observe_needs_a_tracker_and_runs_open_loop_only(tmp_path, capsys):
    sol = small_solution(tmp_path)
    with SimulatedRig() as sim:  # no plant: no tracker in its rig file
        rig = tmp_path / "rig.toml"
        rig.write_text(sim.rig_toml(rate_hz=20.0))
        assert main(["run", str(sol), "--rig", str(rig), "--observe", "--log", str(tmp_path / "a.jsonl")]) == 2
        assert "tracker: is required for --observe" in capsys.readouterr().err
        assert main(["run", str(sol), "--rig", str(rig), "--observe", "--closed-loop",
                     "--log", str(tmp_path / "b.jsonl")]) == 2
        assert "--observe: runs open loop" in capsys.readouterr().err
    assert not (tmp_path / "a.jsonl").exists() and not (tmp_path / "b.jsonl").exists()


def test_rig_sim_plays_a_robot_that_is_not_the_solutions(tmp_path):
    """``rig-sim --plant-magnetization-*``: the plant's moments are the built robot's."""
    import argparse

    from mcr_opt.replay.chain import design_from_solution
    from mcr_opt.rig.simulator_command import add_arguments, make_plant
    from mcr_opt.solution import load_solution

    sol = small_solution(tmp_path)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--plant", str(sol), "--plant-magnetization-deg", "5", "--plant-magnetization-scale",
                              "0.1", "--plant-magnetization-seed", "4"])
    plant = make_plant(args)
    built = RigCondition(magnetization_turn_rad=float(np.radians(5)), magnetization_scale=0.1,
                         magnetization_seed=4).placed(design_from_solution(load_solution(sol))[0])[0]
    assert np.allclose(plant.placed_design.moments_body_Am2, built.moments_body_Am2)
    args = parser.parse_args(["--plant", str(sol), "--plant-magnetization-deg", "50"])
    with pytest.raises(InputError, match="--plant-magnetization-deg"):
        make_plant(args)


def test_simulate_and_robustness_take_the_fabrication_tolerance(tmp_path, capsys):
    sol = small_solution(tmp_path)
    sim = tmp_path / "sim.json"
    assert main(["simulate", str(sol), "-o", str(sim), "--magnetization-deg", "8", "--magnetization-scale", "0.1",
                 "--magnetization-seed", "2"]) == 0
    cond = json.loads(sim.read_text())["rig_condition"]
    assert cond["magnetization_turn_rad"] == pytest.approx(np.radians(8)) and cond["magnetization_seed"] == 2
    out = tmp_path / "rb"
    assert main(["robustness", str(sol), "-o", str(out), "--draws", "3", "--no-figures", "--no-progress",
                 "--workers", "1", "--magnetization-deg", "3", "--magnetization-scale", "0.05"]) == 0
    text = (out / "robustness.txt").read_text()
    assert "magnetization_deg = 3" in text and "magnetization turned 3 deg (robot 4)" in text
    assert main(["robustness", str(sol), "-o", str(tmp_path / "rb2"), "--magnetization-deg", "-1"]) == 2
    assert "--magnetization-deg" in capsys.readouterr().err


def test_frames_the_closed_loop_refused_and_empty_runs_are_not_fitted(observed, tmp_path):
    """A frame the closed loop's judge refused is dropped; a run that faulted before any
    frame (appended before a good one, as logs are) is skipped, not a crash."""
    from mcr_opt.as_built.observations import read_runs
    from mcr_opt.solution import load_solution

    folder, sol, log = observed
    lines = log.read_text().splitlines()
    start, end = json.loads(lines[0]), json.loads(lines[-1])
    faulted = [json.dumps(start), json.dumps({**end, "outcome": "fault", "rows_done": 0})]

    def refuse(entry):
        entry["closed_loop"] = {"status": "open loop (refused frame: mirrored: ...)"}

    both = tmp_path / "both.jsonl"
    both.write_text("\n".join(faulted + _edit_row(lines, refuse)) + "\n")
    runs = read_runs(both, load_solution(sol).fingerprint)
    assert [len(r.observations) for r in runs] == [0, 49]  # 49 row frames + the final one, less the refused
    assert any("refused frame" in why for _, why in runs[1].dropped)
    out = tmp_path / "asbuilt.toml"
    assert main(["identify", str(both), "--solution", str(sol), "-o", str(out), "--noise-mm", "0.1"]) == 0
