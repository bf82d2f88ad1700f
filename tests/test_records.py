"""Records are what they say: a saved change is written, ``replace`` checks what it
builds as the file reader does, and nothing in a record changes in place."""

import json

import numpy as np
import pytest

import mcr_opt
from mcr_opt.record import FrozenDict
from small_solutions import small_solution


@pytest.fixture
def loaded(tmp_path):
    return mcr_opt.load_solution(small_solution(tmp_path)), tmp_path


def test_a_saved_change_is_what_is_written(loaded):
    solution, folder = loaded
    assert len(solution.schedule) == 20
    shorter = solution.replace(schedule=solution.schedule[:2])
    shorter.save(folder / "short.json")
    again = mcr_opt.load_solution(folder / "short.json")
    assert len(again.schedule) == 2 == len(json.loads((folder / "short.json").read_text())["schedule"])
    assert np.array_equal(again.schedule[1][1], solution.schedule[1][1])
    # the keys the record does not model are kept as the source had them
    source = json.loads((folder / "short.json").read_text())
    assert source["format"] == "mcr-opt/solution" and source["problem"] == solution.name
    # and a record's document is its own: the moments as the record holds them
    turned = solution.replace(moments_body_Am2=solution.moments_body_Am2[::-1])
    assert np.array_equal(turned.document["robot"]["magnetization_Am2"], solution.moments_body_Am2[::-1])
    # an unchanged save round-trips
    solution.save(folder / "same.json")
    same = mcr_opt.load_solution(folder / "same.json")
    assert np.array_equal(same.moments_body_Am2, solution.moments_body_Am2)
    assert len(same.schedule) == len(solution.schedule) and all(
        s == t and np.array_equal(a, b) for (s, a), (t, b) in zip(same.schedule, solution.schedule))


@pytest.mark.parametrize("changes, key", [
    ({"n_links": -3}, "robot.n_links"),
    ({"link_length_m": 0.0}, "robot.link_length_m"),
    ({"joint_stiffness": -np.ones((2, 3))}, "robot.joint_stiffness_Nm_per_rad"),
    ({"moments_body_Am2": np.ones((3, 3))}, "robot.magnetization_Am2"),
    ({"schedule": ((0.5, np.zeros(3)),)}, "schedule[0].insertion_m"),
    ({"schedule": ()}, "schedule"),
    ({"base_rotation": 2 * np.eye(3)}, "base_frame.rotation"),
    ({"nonsense": 1}, "nonsense"),
])
def test_replace_refuses_what_the_reader_refuses(loaded, changes, key):
    solution, _ = loaded
    with pytest.raises(mcr_opt.InputError) as err:
        solution.replace(**changes)
    assert err.value.key == key and err.value.file == "<in code>"


def test_records_do_not_change_in_place(loaded, tmp_path):
    solution, _ = loaded
    with pytest.raises(ValueError):
        solution.moments_body_Am2[0, 0] = 1.0
    with pytest.raises(ValueError):
        solution.schedule[0][1][0] = 1.0
    with pytest.raises((TypeError, AttributeError)):
        solution.schedule.append((0.0, np.zeros(3)))
    with pytest.raises(TypeError):
        solution.metrics["mean_spatial_error_mm"] = 0.0
    # the document is a copy: changing it changes nothing in the record
    doc = solution.document
    doc["schedule"].clear()
    assert len(solution.schedule) == 20 and len(solution.document["schedule"]) == 20
    from problem_text import braided_problem

    path = tmp_path / "p.toml"
    path.write_text(braided_problem("p", [[0, 0, 0], [0, 20, 0]]))
    problem = mcr_opt.load_problem(path)
    with pytest.raises(ValueError):
        problem.path_joint_angles_rad[0, 0] = 1.0
    with pytest.raises(ValueError):
        problem.base_rotation[0, 0] = 2.0
    assert isinstance(problem.ipopt_options, FrozenDict)
    with pytest.raises(TypeError):
        problem.ipopt_options["max_iter"] = 1


def test_frozen_after_pickle_and_copy_and_flags_cannot_be_undone(loaded):
    import copy
    import pickle

    solution, _ = loaded
    for again in (pickle.loads(pickle.dumps(solution)), copy.deepcopy(solution)):
        with pytest.raises(ValueError):
            again.schedule[0][1][0] = 9.0
        with pytest.raises(ValueError):
            again.moments_body_Am2[0, 0] = 1.0
        with pytest.raises(TypeError):
            again.metrics["x"] = 1
    with pytest.raises(ValueError):
        solution.joint_stiffness.flags.writeable = True


def test_a_changed_robot_drops_what_was_computed_from_the_old_one(loaded, tmp_path):
    import json as _json

    solution, folder = loaded
    doc = solution.document
    doc["steps"], doc["starts"], doc["base_frame"]["note"] = [{"inserted_links": 1}], [{"index": 0}], "kept"
    doc["metrics"] = {"mean_spatial_error_mm": 0.5}
    (folder / "more.json").write_text(_json.dumps(doc))
    more = mcr_opt.load_solution(folder / "more.json")
    stiffer = more.replace(joint_stiffness=2 * more.joint_stiffness).document
    assert "steps" not in stiffer and "starts" not in stiffer and stiffer["metrics"] == {}
    assert stiffer["base_frame"]["note"] == "kept"  # keys the record does not model stay
    renamed = more.replace(name="other").document  # nothing physical changed: all kept
    assert renamed["steps"] == doc["steps"] and renamed["metrics"] == doc["metrics"]
