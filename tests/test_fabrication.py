"""The fabrication tolerance as a rig condition: each link's moment turned by a fixed
angle about a seeded axis normal to it and scaled, checked against its definition and
finite differences, and carried by the replay exactly once."""

import numpy as np
import pytest

from mcr_opt.rig_conditions import (ERROR_CLASSES, FabricationError, RigCondition, robust_spec_from_sizes,
                                    robust_spec_from_json)
from mcr_opt.replay.chain import replay
from small_solutions import ROWS, design


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_each_direction_is_turned_by_the_angle_and_the_moment_scaled():
    rng = np.random.default_rng(0)
    u = unit(rng.normal(size=(6, 3)))
    fab = FabricationError.seeded(6, np.radians(5.0), 0.1, seed=7)
    b = fab.directions(u)
    assert np.allclose(np.linalg.norm(b, axis=1), 1.0)
    assert np.allclose(np.degrees(np.arccos(np.clip(np.sum(b * u, axis=1), -1, 1))), 5.0)
    assert np.all(np.abs(fab.factors - 1.0) <= 0.1) and np.ptp(fab.factors) > 0
    m = 3e-3 * u
    built = fab.moments(m)
    assert np.allclose(np.linalg.norm(built, axis=1), 3e-3 * fab.factors)
    # seeded: the same robot again, another seed another robot
    assert np.array_equal(FabricationError.seeded(6, 0.1, 0.1, 7).axes, fab.axes)
    assert not np.allclose(FabricationError.seeded(6, 0.1, 0.1, 8).axes, fab.axes)


def test_direction_jacobian_matches_central_differences():
    rng = np.random.default_rng(1)
    u = unit(rng.normal(size=(4, 3)))
    fab = FabricationError.seeded(4, np.radians(10.0), 0.0, seed=2)
    J = fab.direction_jacobian(u)
    h = 1e-6
    for i in range(4):
        for j in range(3):
            du = np.zeros_like(u)
            du[i, j] = h
            fd = (fab.directions(u + du) - fab.directions(u - du))[i] / (2 * h)
            assert np.allclose(J[i][:, j], fd, atol=1e-7), (i, j)


def test_the_replay_carries_the_built_robot_once():
    """A condition's replay equals the nominal replay of the design with its moments built."""
    from dataclasses import replace

    cond = RigCondition(magnetization_turn_rad=np.radians(8.0), magnetization_scale=0.1, magnetization_seed=4)
    d = design()
    built = replace(d, moments_body_Am2=cond.built(2).moments(d.moments_body_Am2))
    a = replay(d, ROWS, 10, None, condition=cond)
    b = replay(built, ROWS, 10, None)
    assert np.allclose(a.frames[-1].points_m, b.frames[-1].points_m, atol=1e-12)
    assert not np.allclose(a.frames[-1].points_m, replay(d, ROWS, 10, None).frames[-1].points_m, atol=1e-5)
    placed, rest = cond.placed(d)
    assert not rest.has_fabrication_error  # applied once: the rest of the condition has none


def test_robust_classes_make_seeded_robots_and_round_trip():
    spec = robust_spec_from_sizes({"magnetization_deg": 3.0, "magnetization_scale": 0.05})
    labels = [c.label for c in spec.scenarios(include_nominal=False)]
    assert len(labels) == 8 and len(set(labels)) == 8
    draws = spec.draws(5, seed=1)
    assert all(d.magnetization_turn_rad == pytest.approx(np.radians(3.0)) and d.magnetization_scale == 0.05
               for d in draws)
    again, _ = robust_spec_from_json(spec.to_json())
    assert {c.key: c.size for c in again.classes} == {"magnetization_deg": 3.0, "magnetization_scale": 0.05}
    cond = spec.scenarios(include_nominal=False)[0]
    assert RigCondition.from_json(cond.to_json()) == cond
    assert {"magnetization_deg", "magnetization_scale"} <= set(ERROR_CLASSES)
