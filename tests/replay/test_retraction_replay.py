"""Retraction (docs/replay.md, "Retraction"): ``Replayer.withdraw``, the insertion run
backwards, ``simulate --retract`` and the solution's ``retraction`` key.

Checked against: a straight robot at zero field, the closed form of a uniformly
magnetized cantilever (the segmented chain's own, at small angles), the insertion's own
in-between states (the reversal is the exact time reversal of the field-first rows), a
second insertion after a full retraction, and hand-written solution files for the CLI.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.replay.chain import ChainDesign, Replayer
from mcr_opt.replay.retraction import frame_path_error_mm, retract, reversed_schedule
from mcr_opt.solution import load_solution, retraction_document

N, L, S = 2, 10e-3, 10
SEG = L / S
I_BEND = math.pi * (2e-3) ** 4 / 64
K = np.array([500e3 * I_BEND, 500e3 * I_BEND, 10000e3 * 2 * I_BEND]) / L
M_LINK = 100e3 * math.pi * ((2e-3) ** 2 - (1e-3) ** 2) / 4 * L
MOMENTS = np.array([[0.0, 0.0, M_LINK], [M_LINK * 0.6, 0.0, M_LINK * 0.8]])
ROWS = [(SEG * i, np.array([4e-3 * i / 20, 0.0, 1e-3])) for i in range(1, 21)]
PATH = [[0, 0, 0], [0, 0, L], [0, 0, 2 * L]]


def design(moments=MOMENTS, n=N):
    return ChainDesign(L, np.tile(K, (n, 1)), np.asarray(moments, dtype=float))


def test_straight_robot_at_zero_field_stays_straight_and_withdraws_one_increment_per_row():
    rows = [(s, np.zeros(3)) for s, _ in ROWS]
    out = retract(design(), rows, reversed_schedule(rows), S, PATH)
    frames = out.result.frames
    assert len(frames) == len(rows)
    for k, f in enumerate(frames, start=1):
        assert f.insertion_m == pytest.approx(N * L - k * SEG, abs=1e-12)
        assert len(f.joint_angles_rad) == N * S - k
        np.testing.assert_array_equal(f.joint_angles_rad, 0.0)
        np.testing.assert_allclose(f.points_m[:, :2], 0.0, atol=1e-15)
        np.testing.assert_allclose(f.points_m[-1, 2], f.insertion_m, rtol=1e-12)
    assert out.result.stable_throughout
    assert out.metrics()["max_path_error_mm"] == pytest.approx(0.0, abs=1e-9)


def test_withdrawn_chain_matches_the_cantilever_closed_form():
    """One link, magnetized uniformly along its axis, in a small constant field across it.
    Joint j of n free segments carries the torque of the n - j segments distal to it,
    (n - j) (m/S) B (cos theta ~ 1), on a stiffness S k: the tip angle is
    m B n (n + 1) / (2 S^2 k), for every length the retraction leaves out."""
    d = design(np.array([[0.0, 0.0, M_LINK]]), n=1)
    B = 2.0 * S * K[1] * 5e-3 / (M_LINK * (S + 1))  # 5 mrad at the tip when all is out
    rows = [(SEG * i, np.array([B, 0.0, 0.0])) for i in range(1, S + 1)]
    out = retract(d, rows, reversed_schedule(rows), S)
    checked = 0
    for f in out.result.frames:
        n = len(f.joint_angles_rad)
        if n == 0:
            continue
        expected = M_LINK * B * n * (n + 1) / (2 * S ** 2 * K[1])
        assert np.sum(f.joint_angles_rad[:, 1]) == pytest.approx(expected, rel=2e-5)  # cos: ~theta^2
        checked += 1
    assert checked == S - 1


def test_reversed_insertion_passes_back_through_the_insertions_own_states():
    """Row (s_(r-1), B_r) of the reversal is the insertion's state after row r's field and
    before its advance, to the equilibrium tolerance (the withdraw takes the base segment)."""
    out = retract(design(), ROWS, reversed_schedule(ROWS), S)
    R = len(ROWS)
    for r in (R, 14, 7, 2):
        robot = Replayer(design(), S)
        for s, B in ROWS[:r - 1]:
            robot.row(s, B)
        midway = robot.row(ROWS[r - 2][0], ROWS[r - 1][1])
        got = out.result.frames[R - r]
        assert got.insertion_m == pytest.approx(midway.insertion_m, abs=1e-12)
        np.testing.assert_allclose(got.joint_angles_rad, midway.joint_angles_rad, rtol=0, atol=1e-9)


def test_insert_retract_insert_returns_to_the_start():
    robot = Replayer(design(), S)
    first = [robot.row(s, B) for s, B in ROWS]
    back = [robot.withdraw(s, B) for s, B in reversed_schedule(ROWS)]
    assert back[-1].insertion_m == 0.0 and len(back[-1].joint_angles_rad) == 0
    np.testing.assert_array_equal(back[-1].points_m, [[0.0, 0.0, 0.0]])
    again = [robot.row(s, B) for s, B in ROWS]
    for a, b in zip(first, again):
        np.testing.assert_allclose(b.joint_angles_rad, a.joint_angles_rad, rtol=0, atol=1e-9)


def test_withdraw_refuses_to_go_out():
    robot = Replayer(design(), S)
    robot.row(5 * SEG, np.zeros(3))
    with pytest.raises(ValueError, match="beyond"):
        robot.withdraw(6 * SEG, np.zeros(3))


def test_frame_path_error_is_the_fig8_error_at_whole_links():
    """At a whole-link insertion t the per-frame error is the mean distance of link ends
    1..t to path points 1..t (hand-computed on a bent path for a straight robot)."""
    rows = [(s, np.zeros(3)) for s, _ in ROWS]
    bent = np.array([[0, 0, 0], [0, 0, L], [L * math.sin(0.3), 0, L + L * math.cos(0.3)]])
    out = retract(design(), rows, reversed_schedule(rows), S, bent)
    at_one_link = [f for f in out.result.frames if abs(f.insertion_m - L) < 1e-12][0]
    assert frame_path_error_mm(at_one_link, L, S, bent) == pytest.approx(0.0, abs=1e-9)
    full = out.insertion.frames[-1]
    hand = np.linalg.norm(np.array([0, 0, 2 * L]) - bent[2]) / 2 * 1e3
    assert frame_path_error_mm(full, L, S, bent) == pytest.approx(hand, rel=1e-12)


# --- the CLI and the solution key ------------------------------------------------------------------
def solution_doc(retraction=None):
    doc = {"format": "mcr-opt/solution", "version": 1, "problem": "two-link",
           "robot": {"n_links": N, "link_length_m": L, "joint_stiffness_Nm_per_rad": np.tile(K, (N, 1)).tolist(),
                     "magnetization_Am2": MOMENTS.tolist()},
           "path": {"link_points_m": PATH},
           "schedule": [{"insertion_m": s, "field_T": B.tolist()} for s, B in ROWS]}
    if retraction is not None:
        doc["retraction"] = retraction
    return doc


DESIGNED_ROWS = [(N * L - k * SEG, np.array([1e-3, 0.0, 2e-3 - 1e-4 * k])) for k in range(1, N * S + 1)]


def simulate(capsys, *argv):
    code = main(["simulate", *map(str, argv)])
    captured = capsys.readouterr()
    return code, captured.err.strip().splitlines(), captured.out


def test_retraction_key_round_trips_and_simulate_uses_it(tmp_path, capsys):
    path = tmp_path / "sol.json"
    path.write_text(json.dumps(solution_doc(retraction_document(DESIGNED_ROWS, source="designed"))))
    loaded = load_solution(path)
    assert len(loaded.retraction_schedule) == len(DESIGNED_ROWS)
    for (s, B), (s0, B0) in zip(loaded.retraction_schedule, DESIGNED_ROWS):
        assert s == s0
        np.testing.assert_array_equal(B, B0)
    out = tmp_path / "sim.json"
    code, err, _ = simulate(capsys, path, "-o", out, "--retract")
    assert code == 0, err
    doc = json.loads(out.read_text())
    assert doc["retraction"] is True and doc["retraction_schedule"] == "designed"
    assert [f["field_T"] for f in doc["frames"]] == [B.tolist() for _, B in DESIGNED_ROWS]
    expected = retract(design(), ROWS, DESIGNED_ROWS, S, PATH)
    for f, e in zip(doc["frames"], expected.result.frames):
        np.testing.assert_allclose(np.array(f["joint_angles_rad"]).reshape(-1, 3), e.joint_angles_rad, atol=1e-12)
        assert "path_error_mm" in f
    assert set(doc["insertion_metrics"]) >= {"mean_spatial_error_mm", "mean_path_error_mm", "stable_throughout"}
    # the insertion run backwards, forced
    code, err, _ = simulate(capsys, path, "-o", tmp_path / "rev.json", "--retract", "reversed")
    assert code == 0, err
    rev = json.loads((tmp_path / "rev.json").read_text())
    assert rev["retraction_schedule"] == "reversed"
    assert [f["field_T"] for f in rev["frames"]] == [B.tolist() for _, B in reversed_schedule(ROWS)]


BAD = {
    "no retraction to replay": (None, "retraction"),
    "version": ({"version": 2, "schedule": []}, "retraction.version"),
    "not a table": ([1, 2], "retraction"),
    "empty": ({"version": 1, "schedule": []}, "retraction.schedule"),
    "goes out": ({"version": 1, "schedule": [{"insertion_m": 0.015, "field_T": [0, 0, 0]},
                                             {"insertion_m": 0.018, "field_T": [0, 0, 0]}]},
                 "retraction.schedule[1].insertion_m"),
    "beyond the insertion": ({"version": 1, "schedule": [{"insertion_m": 0.03, "field_T": [0, 0, 0]}]},
                             "retraction.schedule[0].insertion_m"),
    "field shape": ({"version": 1, "schedule": [{"insertion_m": 0.01, "field_T": [0, 0]}]},
                    "retraction.schedule[0].field_T"),
    "field too strong": ({"version": 1, "schedule": [{"insertion_m": 0.01, "field_T": [5.0, 0, 0]}]},
                         "retraction.schedule[0].field_T"),
}


@pytest.mark.parametrize("label", list(BAD))
def test_bad_retraction_exits_2_naming_the_key(label, tmp_path, capsys):
    retraction, key = BAD[label]
    path = tmp_path / "sol.json"
    path.write_text(json.dumps(solution_doc(retraction)))
    out = tmp_path / "sim.json"
    code, err, _ = simulate(capsys, path, "-o", out, "--retract", "designed")
    assert code == 2
    assert len(err) == 1 and str(path) in err[0] and key in err[0], err
    assert not out.exists()


def test_bad_retract_value_exits_2(tmp_path, capsys):
    path = tmp_path / "sol.json"
    path.write_text(json.dumps(solution_doc()))
    with pytest.raises(SystemExit) as exc:
        main(["simulate", str(path), "-o", str(tmp_path / "s.json"), "--retract", "backwards"])
    assert exc.value.code == 2
    assert not (tmp_path / "s.json").exists()
