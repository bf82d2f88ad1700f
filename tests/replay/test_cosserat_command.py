"""``mcr-opt simulate --model cosserat [--friction MU]``: what it writes and what it refuses."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.rig_conditions import RigCondition
from mcr_opt.replay.cosserat import replay_rod
from small_solutions import solution_doc

ROWS = [(1e-3 * i, [2e-3 * i / 10, 0.0, 1e-3]) for i in range(1, 11)]  # one link out: a short, quick replay


def write(tmp_path, doc, name="sol.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


@pytest.fixture
def sol(tmp_path):
    doc = solution_doc(ROWS)
    doc["robot"]["diameter_m"] = 2e-3
    return write(tmp_path, doc)


def run(capsys, *argv):
    code = main(["simulate", *map(str, argv)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_rod_replay_writes_the_chain_format_with_the_rig_condition(sol, tmp_path, capsys, monkeypatch):
    import mcr_opt.replay.cosserat as cosserat

    seen = {}

    def recording(*args, **kwargs):
        seen.update(kwargs)
        return replay_rod(*args, **kwargs)

    monkeypatch.setattr(cosserat, "replay_rod", recording)
    out = tmp_path / "sim.json"
    code, _, err = run(capsys, sol, "-o", out, "--model", "cosserat", "--field-scale", "1.1")
    assert code == 0, err
    doc = json.loads(out.read_text())
    assert doc["model"] == "cosserat" and doc["friction_mu"] == 0.0
    assert doc["rig_condition"]["gain"] == 1.1
    chain = tmp_path / "chain.json"
    assert run(capsys, sol, "-o", chain)[0] == 0
    chain_doc = json.loads(chain.read_text())
    assert chain_doc["model"] == "chain"
    for fr, fc in zip(doc["frames"], chain_doc["frames"]):
        assert fr["joint_angles_rad"] is None and fr["min_hessian_eig"] is None
        assert np.shape(fr["points_m"]) == np.shape(fc["points_m"])  # the same 1 mm stations
    # the flag reached the rod as its rig condition
    assert RigCondition(**{**seen["condition"].__dict__, "label": ""}) == RigCondition(label="", gain=1.1)


@pytest.mark.parametrize("argv, key", [
    (["--friction", "0.1"], "--friction"),  # the chain's wall is frictionless
    (["--model", "cosserat", "--friction", "0.1"], "--friction"),  # no lumen: no wall to rub on
    (["--model", "cosserat", "--friction", "-1"], "--friction"),
    (["--model", "cosserat", "--friction", "nan"], "--friction"),
    (["--model", "cosserat", "--retract"], "--retract"),
])
def test_what_the_rod_cannot_replay_exits_2_naming_the_flag(argv, key, sol, tmp_path, capsys):
    code, _, err = run(capsys, sol, "-o", tmp_path / "sim.json", *argv)
    assert code == 2 and key in err and "Traceback" not in err
    assert not (tmp_path / "sim.json").exists()


def test_rod_needs_the_diameter(tmp_path, capsys):
    sol = write(tmp_path, solution_doc(ROWS))  # no robot.diameter_m
    code, _, err = run(capsys, sol, "-o", tmp_path / "sim.json", "--model", "cosserat")
    assert code == 2 and "robot.diameter_m" in err
