"""``mcr-opt simulate``: its rig-error flags, its refusals at the door, and its imports.

The solution files are written here by hand (a small 2-link robot, the paper's section
and moduli, one field per 1 mm row), so nothing is solved. The flags are checked against
:func:`replay` called with the :class:`RigCondition` they describe; the refusals against
docs/file-formats.md, errors (exit 2, one line naming the file and the key, nothing written).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.rig_conditions import RigCondition
from mcr_opt.replay.chain import Replayer, replay

from small_solutions import K, MOMENTS, ROWS, design, solution_doc

SAME_RAD = 1e-12  # the CLI and a direct replay run the same code: round-off only


@pytest.fixture
def sol(tmp_path):
    path = tmp_path / "sol.json"
    path.write_text(json.dumps(solution_doc()))
    return path


def simulate(capsys, *argv):
    code = main(["simulate", *map(str, argv)])
    captured = capsys.readouterr()
    return code, captured.err.strip().splitlines(), captured.out


def frames_q(path):
    return [np.array(f["joint_angles_rad"], dtype=float).reshape(-1, 3) for f in json.loads(path.read_text())["frames"]]


def assert_same_frames(sim_path, result):
    got = frames_q(sim_path)
    assert len(got) == len(result.frames)
    for q, f in zip(got, result.frames):
        np.testing.assert_allclose(q, f.joint_angles_rad.reshape(-1, 3), rtol=0, atol=SAME_RAD)


# --- flags: one RigCondition -------------------------------------------------------------------
FLAG_CASES = {
    "nominal": ([], RigCondition()),
    "gain and offset": (["--field-scale", "1.2", "--field-offset-mT", "0.5", "-0.3", "1"],
                        RigCondition(gain=1.2, field_offset_T=(0.5e-3, -0.3e-3, 1e-3))),
    "advance first": (["--advance-first"], RigCondition(advance_first=True)),
    "stiffness": (["--stiffness-scale", "0.7"], RigCondition(stiffness_scale=0.7)),
    "misalignment": (["--misalignment-deg", "3", "-2"],
                     RigCondition(misalignment_rad=(math.radians(3), math.radians(-2)))),
    "imperfection": (["--imperfection-deg", "0.5", "--imperfection-seed", "7"],
                     RigCondition(imperfection_rad=math.radians(0.5), imperfection_seed=7)),
}


@pytest.mark.parametrize("label", list(FLAG_CASES))
def test_flags_replay_under_the_rig_condition_they_name(label, sol, tmp_path, capsys):
    argv, condition = FLAG_CASES[label]
    out = tmp_path / "sim.json"
    code, err, _ = simulate(capsys, sol, "-o", out, *argv)
    assert code == 0, err
    expected = replay(design(), [(s, np.array(B)) for s, B in ROWS], 10, solution_doc()["path"]["link_points_m"],
                      condition=condition)
    assert_same_frames(out, expected)
    doc = json.loads(out.read_text())
    assert doc["metrics"]["mean_spatial_error_mm"] == pytest.approx(expected.mean_spatial_error_mm, rel=1e-12)
    # frames keep the commanded field; the condition is recorded when there is one
    np.testing.assert_array_equal(doc["frames"][-1]["field_T"], ROWS[-1][1])
    if label == "nominal":
        assert "rig_condition" not in doc
    else:
        recorded = RigCondition.from_json(doc["rig_condition"])
        assert recorded == RigCondition(**{**condition.__dict__, "label": recorded.label})


def test_rig_errors_change_the_replay(sol, tmp_path, capsys):
    """The field and stiffness flags act: each one moves the tip (so the equality above is
    not vacuous). Not --advance-first and --imperfection-deg: on this schedule every row
    has one minimum, which the robot reaches whichever operation comes first and from
    whichever starting angles (they matter between branches); the next test covers them."""
    tips = {}
    for label, (argv, _) in FLAG_CASES.items():
        out = tmp_path / f"{label}.json"
        assert simulate(capsys, sol, "-o", out, *argv)[0] == 0
        tips[label] = np.array(json.loads(out.read_text())["frames"][-1]["points_m"][-1])
    for label, tip in tips.items():
        if label not in ("nominal", "advance first", "imperfection"):
            assert np.linalg.norm(tip - tips["nominal"]) > 1e-7, label


@pytest.mark.parametrize("label", list(FLAG_CASES))
def test_flags_reach_the_replay_as_one_condition(label, sol, tmp_path, capsys, monkeypatch):
    import importlib

    replay_module = importlib.import_module("mcr_opt.replay.chain")
    seen = {}

    def recording_replay(*args, **kwargs):
        seen.update(kwargs)
        return replay(*args, **kwargs)

    monkeypatch.setattr(replay_module, "replay", recording_replay)
    argv, condition = FLAG_CASES[label]
    assert simulate(capsys, sol, "-o", tmp_path / "sim.json", *argv)[0] == 0
    got = seen["condition"]
    assert RigCondition(**{**got.__dict__, "label": ""}) == RigCondition(**{**condition.__dict__, "label": ""})
    assert seen["perturbation_rad"] == 0.0


def test_perturb_deg_is_kept(sol, tmp_path, capsys):
    out = tmp_path / "sim.json"
    assert simulate(capsys, sol, "-o", out, "--perturb-deg", "0.5")[0] == 0
    expected = replay(design(), [(s, np.array(B)) for s, B in ROWS], 10, perturbation_rad=math.radians(0.5))
    assert_same_frames(out, expected)


BAD_FLAGS = [
    ("--field-scale", ["--field-scale", "0"]),
    ("--field-scale", ["--field-scale", "nan"]),
    ("--field-offset-mT", ["--field-offset-mT", "0", "200", "0"]),
    ("--misalignment-deg", ["--misalignment-deg", "45", "0"]),
    ("--misalignment-deg", ["--misalignment-deg", "inf", "0"]),
    ("--stiffness-scale", ["--stiffness-scale", "-1"]),
    ("--imperfection-deg", ["--imperfection-deg", "30"]),
    ("--imperfection-seed", ["--imperfection-seed", "-3"]),
    ("--perturb-deg", ["--perturb-deg", "nan"]),
    ("--segments-per-link", ["--segments-per-link", "0"]),
]


@pytest.mark.parametrize("flag,argv", BAD_FLAGS)
def test_bad_flag_values_exit_2_naming_the_flag(flag, argv, sol, tmp_path, capsys):
    out = tmp_path / "sim.json"
    code, err, _ = simulate(capsys, sol, "-o", out, *argv)
    assert code == 2 and len(err) == 1 and flag in err[0], err
    assert not out.exists()


# --- refusals at the door ------------------------------------------------------------------------
def test_output_that_is_the_input_is_refused(sol, tmp_path, capsys):
    before = sol.read_bytes()
    for same in (sol, tmp_path / "." / "sol.json", tmp_path / "sub" / ".." / "sol.json"):
        (tmp_path / "sub").mkdir(exist_ok=True)
        code, err, _ = simulate(capsys, sol, "-o", same)
        assert code == 2 and len(err) == 1, err
        assert str(sol) in err[0] and "-o" in err[0], err  # names the input (and the output's flag)
    link = tmp_path / "link.json"
    link.symlink_to(sol)
    code, err, _ = simulate(capsys, link, "-o", sol)
    assert code == 2 and "link.json" in err[0] and str(sol) in err[0], err
    assert sol.read_bytes() == before


def write_bad(tmp_path, edit):
    doc = solution_doc()
    edit(doc)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc))  # json writes NaN / Infinity tokens, as a careless writer would
    return path


BAD_SOLUTIONS = {
    "1e6 T field": ("schedule[3].field_T", lambda d: d["schedule"][3].update(field_T=[1e6, 0, 0])),
    "1.5 T field": ("schedule[0].field_T", lambda d: d["schedule"][0].update(field_T=[0, 0, -1.5])),
    "NaN field": ("schedule[2].field_T", lambda d: d["schedule"][2].update(field_T=[0, float("nan"), 0])),
    "infinite field": ("schedule[2].field_T", lambda d: d["schedule"][2].update(field_T=[float("inf"), 0, 0])),
    "beyond the robot": ("schedule[5].insertion_m", lambda d: d["schedule"][5].update(insertion_m=0.5)),
    "NaN insertion": ("schedule[1].insertion_m", lambda d: d["schedule"][1].update(insertion_m=float("nan"))),
    "NaN moment": ("robot.magnetization_Am2", lambda d: d["robot"]["magnetization_Am2"][0].__setitem__(1, float("nan"))),
    "NaN stiffness": ("robot.joint_stiffness_Nm_per_rad",
                      lambda d: d["robot"]["joint_stiffness_Nm_per_rad"][1].__setitem__(0, float("nan"))),
    "NaN length": ("robot.link_length_m", lambda d: d["robot"].update(link_length_m=float("nan"))),
}


@pytest.mark.parametrize("label", list(BAD_SOLUTIONS))
def test_absurd_or_non_finite_solution_values_exit_2_at_the_door(label, tmp_path, capsys):
    key, edit = BAD_SOLUTIONS[label]
    bad = write_bad(tmp_path, edit)
    out = tmp_path / "sim.json"
    t0 = time.perf_counter()
    code, err, _ = simulate(capsys, bad, "-o", out)
    assert time.perf_counter() - t0 < 5.0  # refused, not walked to in 1 mT sub-steps
    assert code == 2 and len(err) == 1 and "bad.json" in err[0] and key in err[0], err
    assert not out.exists()


def test_rig_condition_that_makes_an_absurd_field_is_refused(sol, tmp_path, capsys):
    doc = solution_doc([(1e-3, [0.2, 0.0, 0.0])])
    sol.write_text(json.dumps(doc))
    code, err, _ = simulate(capsys, sol, "-o", tmp_path / "sim.json", "--field-scale", "8")
    assert code == 2 and len(err) == 1 and "--field-scale" in err[0] and "schedule[0]" in err[0], err


def test_too_many_segments_is_refused(sol, tmp_path, capsys):
    doc = solution_doc()
    n = 101
    doc["robot"].update(n_links=n, joint_stiffness_Nm_per_rad=np.tile(K, (n, 1)).tolist(),
                        magnetization_Am2=np.tile(MOMENTS[0], (n, 1)).tolist())
    doc["path"]["link_points_m"] = np.zeros((n + 1, 3)).tolist()
    sol.write_text(json.dumps(doc))
    code, err, _ = simulate(capsys, sol, "-o", tmp_path / "sim.json")
    assert code == 2 and len(err) == 1 and "robot.n_links" in err[0] and "1010" in err[0], err


def test_replayer_refuses_an_absurd_field_instead_of_walking_to_it():
    """The library guard (the rig-sim plant calls Replayer.row directly)."""
    robot = Replayer(design(), 10)
    robot.row(1e-3, [1e-3, 0, 0])
    t0 = time.perf_counter()
    for B in ([1e6, 0, 0], [0, np.nan, 0], [0, 0, np.inf]):
        with pytest.raises(ValueError, match="per axis"):
            robot.row(2e-3, B)
    assert time.perf_counter() - t0 < 1.0


# --- imports -------------------------------------------------------------------------------------
HEAVY = ("casadi", "scipy.optimize", "scipy.linalg", "matplotlib", "cvxpy", "dask", "pymoo")


def test_simulate_process_imports_nothing_heavy(sol, tmp_path):
    """The whole command in a fresh interpreter: none of the heavy libraries is imported
    (CasADi alone costs more than the replay; scipy.linalg's package import 0.2 s)."""
    out = tmp_path / "sim.json"
    code = ("import sys\n"
            "from mcr_opt.cli import main\n"
            f"rc = main(['simulate', {str(sol)!r}, '-o', {str(out)!r}])\n"
            f"heavy = sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r} or m in {HEAVY!r})\n"
            "heavy = [m for m in heavy if m != 'scipy.linalg._flapack']  # loaded on its own, by design\n"
            "print(repr((rc, heavy)))\n")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    rc, heavy = eval(res.stdout.strip().splitlines()[-1])
    assert rc == 0 and out.exists()
    assert heavy == [], f"simulate imported {heavy}"
