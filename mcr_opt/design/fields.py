"""Field parametrizations (``[field] parametrization``, ``solve --field``).

A parametrization says which fields the design is free to choose and how the rig's
schedule follows from them. Every one is *affine*: the commanded world fields of all
schedule rows, stacked as a (rows*3,) vector, are ``F = T b + c`` for the variables ``b``
(each component scaled by the coil limit, so ``b`` lies in [-1, 1]). The same object
therefore serves the CasADi NLPs (symbolic ``b``), the replay-based model (numeric ``b``
and the constant Jacobian ``T``) and the solution writer.

- ``steps`` (default): one field per design step (the paper's five field steps); every row
  between two design steps is the linear interpolation between them, from zero field at
  zero insertion (docs/file-formats.md, solution.json).
- ``rows``: one free field per 1 mm row.
- ``fixed``: the problem's ``[field] fixed_mT`` at every row; nothing to design (chosen
  automatically when the problem fixes the field).

Adding a parametrization means adding one subclass here and naming it in
:data:`FIELD_PARAMETRIZATIONS`.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .affine import affine


class FieldParametrization:
    """Base: rows, their insertions, and the affine map from variables to fields."""

    name = ""
    selectable = True  # a user may name it (``fixed`` is chosen by the problem, not by name)
    free_per_row = False  # every row's field its own variables (the NLPs then smooth them)

    def __init__(self, problem):
        self.problem = problem
        self.rows = problem.robot.n_links * problem.segments_per_link
        self.insertions_m = problem.increment_m * np.arange(1, self.rows + 1)
        self.scale = problem.max_field_T
        self.T, self.c = self._affine()
        self.n_vars = self.T.shape[1]

    def _affine(self) -> tuple[np.ndarray, np.ndarray]:
        """(T (rows*3, n_vars), c (rows*3,)): F = T b + c, world frame [T]."""
        return np.zeros((3 * self.rows, 0)), np.zeros(3 * self.rows)

    def row_fields(self, b) -> np.ndarray:
        """(rows, 3) commanded world fields [T] for numeric variables ``b``."""
        return (self.T @ np.asarray(b, dtype=float) + self.c).reshape(self.rows, 3)

    def fields_at_rows(self, b, rows):
        """Stacked fields of the given 1-based rows, CasADi or numpy (affine in b)."""
        idx = np.concatenate([np.arange(3 * (r - 1), 3 * r) for r in rows])
        return affine(self.T[idx], b, self.c[idx]) if self.n_vars else self.c[idx]

    def schedule(self, b) -> list[tuple[float, np.ndarray]]:
        """The rig's schedule (docs/file-formats.md): (insertion_m, commanded field_T) per row."""
        return [(float(s), B) for s, B in zip(self.insertions_m, self.row_fields(b))]

    def from_row_fields(self, row_fields_T) -> np.ndarray:
        """Variables that best reproduce given row fields (least squares), within bounds."""
        if not self.n_vars:
            return np.zeros(0)
        F = np.asarray(row_fields_T, dtype=float).reshape(-1) - self.c
        b = np.linalg.lstsq(self.T, F, rcond=None)[0]
        return np.clip(b, -1.0, 1.0)

    def change_matrix(self) -> np.ndarray:
        """C with (C b + change_offset()) the field change of every row from the previous
        one [T] (row 1 from zero field), for the per-row field-change limit."""
        return self._row_difference() @ self.T

    def change_offset(self) -> np.ndarray:
        return self._row_difference() @ self.c

    def distinct_changes(self) -> tuple[np.ndarray, np.ndarray]:
        """(C, c) of :meth:`change_matrix` / :meth:`change_offset` with repeated rows kept
        once: with ``steps`` every row between two design steps changes the field by the
        same amount, and a limit stated many times over makes the constraint Jacobian
        rank-deficient where it is active. Rows that cannot vary (no variables) are dropped."""
        C, c = self.change_matrix(), self.change_offset()
        keep, seen = [], set()
        for i in range(len(C)):
            if not np.any(C[i]):
                continue
            key = (np.round(C[i], 12).tobytes(), round(float(c[i]), 15))
            if key not in seen:
                seen.add(key)
                keep.append(i)
        return C[keep], c[keep]

    def _row_difference(self) -> np.ndarray:
        """F_r - F_(r-1) of the stacked row fields, F_0 = 0."""
        return np.eye(3 * self.rows) - np.eye(3 * self.rows, k=-3)

    def random_start(self, unit_sample) -> np.ndarray:
        return 2 * np.asarray(unit_sample, dtype=float) - 1

    @property
    def sample_dim(self) -> int:
        return self.n_vars


class Steps(FieldParametrization):
    """One field per design step, rows interpolated linearly (the paper's schedule)."""

    name = "steps"

    def _affine(self):
        pr = self.problem
        S = pr.segments_per_link
        knots = [0] + [t * S for t in pr.design_step_list]  # row index of each knot
        n_b = 3 * (len(knots) - 1)
        T = np.zeros((3 * self.rows, n_b))
        for r in range(1, self.rows + 1):
            j = max(i for i, k in enumerate(knots) if k < r)  # knots[j] < r <= knots[j + 1]
            lo, hi = knots[j], knots[j + 1]
            w = (r - lo) / (hi - lo)
            for a in range(3):
                if j > 0:
                    T[3 * (r - 1) + a, 3 * (j - 1) + a] += (1 - w) * self.scale
                T[3 * (r - 1) + a, 3 * j + a] += w * self.scale
        return T, np.zeros(3 * self.rows)


class Rows(FieldParametrization):
    """One free field per row (1 mm)."""

    name = "rows"
    free_per_row = True

    def _affine(self):
        return self.scale * np.eye(3 * self.rows), np.zeros(3 * self.rows)


class FixedField(FieldParametrization):
    """The problem's one fixed field at every row."""

    name = "fixed"
    selectable = False

    def _affine(self):
        return np.zeros((3 * self.rows, 0)), np.tile(np.asarray(self.problem.fixed_field_T, dtype=float), self.rows)


FIELD_PARAMETRIZATIONS: dict[str, type[FieldParametrization]] = {
    c.name: c for c in (Steps, Rows, FixedField)}
DEFAULT_FIELD_PARAMETRIZATION = "steps"
SELECTABLE = tuple(name for name, cls in FIELD_PARAMETRIZATIONS.items() if cls.selectable)


def field_parametrization_for(problem) -> FieldParametrization:
    """The problem's parametrization (``fixed`` whenever the problem fixes the field)."""
    if problem.fixed_field_T is not None:
        return FixedField(problem)
    name = getattr(problem, "field_parametrization", None) or DEFAULT_FIELD_PARAMETRIZATION
    try:
        cls = FIELD_PARAMETRIZATIONS[name]
    except KeyError:
        raise InputError(problem.file, "field.parametrization",
                         f"must be one of {', '.join(FIELD_PARAMETRIZATIONS)}; got {name!r}") from None
    return cls(problem)
