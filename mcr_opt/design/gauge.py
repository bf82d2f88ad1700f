"""The rotation gauge of a planar design.

When every path joint turns about one body axis (y, or x), turning every link's
magnetization about that axis and every field about the base frame's same axis, by the
same angle, maps each planar equilibrium onto itself (the link rotations are all about
that axis and commute with the turn). A design is therefore one of a circle of
equivalent designs (checked on the bile duct: the residual objective of a turned
stage-1 design agrees to 1e-15), and an NLP over it has no isolated minimiser: its
Gauss-Newton Hessian has a near-zero eigenvalue along the turn, and IPOPT's steps
zigzag along it. :class:`RotationGauge` knows the axis and names the variable whose
tie-break fixes the gauge.
"""

from __future__ import annotations

import numpy as np


class RotationGauge:
    """The rotation gauge of a planar problem, or ``None`` from :meth:`of` where there is none."""

    def __init__(self, problem, profile, fields, axis: int):
        self.problem, self.profile, self.fields, self.axis = problem, profile, fields, axis
        self.other = 0 if axis == 1 else 1  # the in-plane body axis normal to the link axis

    @classmethod
    def of(cls, problem, profile, fields):
        """The gauge, if the path is planar and the profile and the fields can turn with it."""
        q = np.asarray(problem.path_joint_angles_rad).reshape(-1, 3)
        if not profile.block or not fields.n_vars:
            return None
        for axis in (1, 0):
            if np.allclose(np.delete(q, axis, axis=1), 0.0, atol=1e-9) and profile.turn_closed(axis):
                return cls(problem, profile, fields, axis)
        return None

    @property
    def component(self) -> int:
        """The variable (index into p) that varies along the gauge: the tip link's
        direction along the other in-plane body axis."""
        column = self.profile.D[3 * (self.profile.n - 1) + self.other]
        return int(np.flatnonzero(column)[0])
