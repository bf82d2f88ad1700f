"""Field parametrizations: the schedule they make, and the field-change limits they state."""

import numpy as np

from mcr_opt.design.fields import Rows, Steps
from design_problems import small


def test_steps_fields_interpolate_from_zero_between_design_steps(tmp_path):
    """The schedule of ``steps``: zero field at zero insertion, the design-step field at
    every whole-link row, linear in between (the rig's schedule, docs/file-formats.md)."""
    problem = small(tmp_path)
    fields = Steps(problem)
    b = np.array([0.1, -0.2, 0.3, 0.5, 0.4, -0.6])
    rows = fields.row_fields(b)
    S = problem.segments_per_link  # 2 rows per link
    B1, B2 = problem.max_field_T * b[:3], problem.max_field_T * b[3:]
    np.testing.assert_allclose(rows[S - 1], B1)
    np.testing.assert_allclose(rows[2 * S - 1], B2)
    np.testing.assert_allclose(rows[0], 0.5 * B1)  # halfway from zero field
    np.testing.assert_allclose(rows[S], 0.5 * (B1 + B2))
    change = (fields.change_matrix() @ b + fields.change_offset()).reshape(-1, 3)
    np.testing.assert_allclose(change, np.diff(np.vstack([np.zeros(3), rows]), axis=0))
    np.testing.assert_allclose(fields.from_row_fields(rows), b)
    free = Rows(problem)
    np.testing.assert_allclose(free.row_fields(free.from_row_fields(rows)), rows)


def test_each_field_change_limit_is_stated_once(tmp_path):
    """With ``steps`` every row between two design steps changes the field by the same
    amount: the distinct rows are one per design step and axis, and they bound exactly
    the changes of every row."""
    problem = small(tmp_path)
    fields = Steps(problem)
    C, c = fields.distinct_changes()
    assert C.shape == (3 * len(problem.design_step_list), fields.n_vars)
    b = np.random.default_rng(5).uniform(-1, 1, fields.n_vars)
    every = fields.change_matrix() @ b + fields.change_offset()
    assert np.isclose(np.max(np.abs(C @ b + c)), np.max(np.abs(every)))
    free = Rows(problem)
    assert free.distinct_changes()[0].shape[0] == 3 * free.rows  # every row its own change
