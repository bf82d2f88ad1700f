"""Robot geometry and material: joint stiffness and link moments (docs/conventions.md, paper Eq. 3)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def second_moments(diameter_m: float) -> tuple[float, float, float]:
    """(Ix, Iy, Iz) of a solid round section: pi d^4/64 for bending, pi d^4/32 polar."""
    i_bend = math.pi * diameter_m**4 / 64.0
    return i_bend, i_bend, 2.0 * i_bend


def magnetized_area(diameter_m: float, core_diameter_m: float) -> float:
    """Cross-section that carries magnetization: the annulus outside the braid core."""
    return math.pi * (diameter_m**2 - core_diameter_m**2) / 4.0


@dataclass(frozen=True)
class Robot:
    """A uniform braided MCR: N identical links of length l (SI units throughout)."""

    n_links: int
    link_length_m: float
    diameter_m: float
    core_diameter_m: float
    magnetization_A_per_m: float
    moduli_Pa: tuple[float, float, float]

    @property
    def joint_stiffness(self) -> np.ndarray:
        """k = (Ex Ix, Ey Iy, Ez Iz) / l per joint [N m / rad], shape (3,)."""
        return np.array(self.moduli_Pa) * np.array(second_moments(self.diameter_m)) / self.link_length_m

    @property
    def joint_stiffness_table(self) -> np.ndarray:
        """One stiffness row per link (its proximal joint), shape (N, 3)."""
        return np.tile(self.joint_stiffness, (self.n_links, 1))

    @property
    def link_volume_m3(self) -> float:
        return magnetized_area(self.diameter_m, self.core_diameter_m) * self.link_length_m

    @property
    def link_moment_Am2(self) -> float:
        """|m| of a fully magnetized link: M V."""
        return self.magnetization_A_per_m * self.link_volume_m3

    @property
    def mean_bending_stiffness(self) -> float:
        """Mean of kx and ky: the scale for dimensionless Hessian eigenvalues (docs/conventions.md)."""
        k = self.joint_stiffness
        return float(0.5 * (k[0] + k[1]))

    @property
    def length_m(self) -> float:
        return self.n_links * self.link_length_m

    def with_moduli(self, moduli_Pa, core_diameter_m=None) -> "Robot":
        """The same robot with other moduli (and optionally another braid core)."""
        return Robot(self.n_links, self.link_length_m, self.diameter_m,
                     self.core_diameter_m if core_diameter_m is None else core_diameter_m,
                     self.magnetization_A_per_m, tuple(float(x) for x in moduli_Pa))
