"""The multistart: seeded, the same answer on any number of workers."""

from dataclasses import replace

import numpy as np

from mcr_opt.design.multistart import ROBUST_STARTS, multistart
from design_problems import small


def test_same_seed_same_answer_any_worker_count(tmp_path):
    problem = small(tmp_path, "free", "residual", starts=4)
    a, ra, _ = multistart(replace(problem, workers=1), progress=False)
    b, rb, _ = multistart(replace(problem, workers=2), progress=False)
    assert a.index == b.index
    np.testing.assert_array_equal(a.directions, b.directions)
    assert [r.design.objective for r in ra] == [r.design.objective for r in rb]
    c, _, _ = multistart(replace(problem, seed=7, workers=1), progress=False)
    assert not np.array_equal(a.directions, c.directions)


def test_robust_design_same_on_one_and_three_workers(tmp_path):
    """The robust stage carries a fixed number of starts, not one per worker."""
    problem = small(tmp_path, "free", "insertion", starts=ROBUST_STARTS + 1)
    assert problem.robust is not None and not problem.robust.declared  # the default table
    a, ra, _ = multistart(replace(problem, workers=1), progress=False)
    b, rb, _ = multistart(replace(problem, workers=3), progress=False)
    assert a.index == b.index
    np.testing.assert_array_equal(a.directions, b.directions)
    np.testing.assert_array_equal(np.array([B for _, B in a.schedule]), np.array([B for _, B in b.schedule]))
    assert [r.objective_value for r in ra] == [r.objective_value for r in rb]
    assert sum("passes" in (r.design.info or {}) for r in ra) == ROBUST_STARTS  # not every start


def test_problem_without_robust_table_is_designed_against_the_default(tmp_path):
    from mcr_opt.design.report import designed_against
    from mcr_opt.rig_conditions import DEFAULT_ROBUST

    problem = small(tmp_path, "free", "insertion", starts=1)
    assert {c.key: c.size for c in problem.robust.classes} == {
        k: (1.0 if v is True else v) for k, v in DEFAULT_ROBUST.items()}
    assert "default rig-error table" in designed_against(problem)
    assert designed_against(replace(problem, robust=None)).startswith("nominal")
