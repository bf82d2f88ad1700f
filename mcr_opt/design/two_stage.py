"""The common part of the formulations that start from the paper's residual.

Stage 1 is the paper's Eq. 2 residual with a link-level stability margin
(:class:`.residual.ResidualNLP`): cheap, and its design is the start of stage 2, which
each subclass solves on the whole insertion (:class:`.insertion_model.InsertionModel`)
in its own way. This base holds what they share: the stage-1 NLP, the magnetization
profile, the field parametrization, the rig conditions designed against, and the map of
stage 1's design into stage 2's variables.
"""

from __future__ import annotations

import numpy as np

from ..rig_conditions import NOMINAL
from .fields import field_parametrization_for
from .formulation_base import Formulation
from .residual import ResidualNLP

STAGE1_MARGIN = 0.05  # link-level stability margin of the starting design (units of k_bar)
# Stage 1 only has to give stage 2 a start: at 20 links it may take 500 iterations to meet
# IPOPT's tolerance, while its design stops changing long before (measured: 103 s against
# ~30 s at 200 iterations), and at 5 links it converges in 30-200.
STAGE1_MAX_ITER = 200


class TwoStageFormulation(Formulation):
    """Stage 1 (the residual NLP) and the variables of stage 2."""

    def __init__(self, problem, conditions=None):
        super().__init__(problem)
        self.stage1 = ResidualNLP(problem, STAGE1_MARGIN, max_iter=STAGE1_MAX_ITER)
        self.profile = self.stage1.profile
        self.fields = field_parametrization_for(problem)
        self.conditions = tuple(conditions) if conditions else (NOMINAL,)

    @property
    def sample_dim(self) -> int:
        return self.stage1.sample_dim

    def start(self, unit_sample):
        return self.stage1.start(unit_sample)

    def stage1_theta(self, x0) -> np.ndarray:
        """The starting design: stage 1's solution in stage 2's variables (p, b)."""
        p, b, *_ = self.stage1.solve(x0)
        rows = self.stage1.fields.row_fields(b)
        return np.concatenate([self.profile.from_directions(self.profile.directions_array(p)),
                               self.fields.from_row_fields(rows)])
