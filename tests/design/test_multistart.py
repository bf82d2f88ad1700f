"""The multistart: seeded, the same answer on any number of workers."""

from dataclasses import replace

import numpy as np

from mcr_opt.design.multistart import multistart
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
