"""Gravity and buoyancy: the ``[environment]`` table of a problem and the ``environment``
keys of a solution (docs/file-formats.md; the physics in docs/conventions.md, "Gravity").

The robot's weight minus the buoyancy of the fluid it displaces is a uniform load per
unit length, w = (rho_robot - rho_fluid) A g, with A = pi d^2 / 4 the robot's whole
section (outer diameter d) and g the gravitational acceleration in the world frame. The
default g = [0, 0, 0] leaves gravity out: every result is then the one without this
module.

Density of the doped elastomer: NdFeB powder (about 7500 kg/m^3) and Ecoflex (about
1070 kg/m^3) mixed 1:1 by mass, so 1 / rho = 0.5 / 7500 + 0.5 / 1070, rho = 1873 kg/m^3;
the default is 1870 (three digits: the constituents' densities are not known better).
The braid core (nylon, about 1140 kg/m^3) is counted at the elastomer's density: it is a
quarter of the section of the robots here, which makes the weight ~7 % high at most.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .fileio import check_array, check_number
from .record import Record

NDFEB_DENSITY = 7500.0  # kg/m^3, sintered/powder NdFeB
ECOFLEX_DENSITY = 1070.0  # kg/m^3, Ecoflex 00-30
# 1:1 by mass: 2 / (1/7500 + 1/1070) = 1872.8 kg/m^3, kept to three digits
ROBOT_DENSITY = 1870.0
DENSITY_MAX = 30000.0  # kg/m^3: above the densest element (osmium, 22590); more is a unit slip
GRAVITY_MAX = 100.0  # m/s^2 per axis: ten g; more is a unit slip (mm/s^2?)
KEYS = ("gravity_m_per_s2", "robot_density_kg_per_m3", "fluid_density_kg_per_m3")


def mix_density(density_a: float, density_b: float, mass_fraction_a: float = 0.5) -> float:
    """The density of a mixture by mass (volumes add): 1 / (x / rho_a + (1 - x) / rho_b)."""
    return 1.0 / (mass_fraction_a / density_a + (1.0 - mass_fraction_a) / density_b)


@dataclass(frozen=True)
class Environment(Record):
    """Gravity (world frame) and the densities that make the robot's net weight. The
    ``[environment]`` table of a problem (:meth:`from_section`), the ``environment`` of a
    solution (:meth:`from_json`) and :meth:`replace` share one check."""

    gravity_m_per_s2: tuple = (0.0, 0.0, 0.0)
    robot_density_kg_per_m3: float = ROBOT_DENSITY
    fluid_density_kg_per_m3: float = 0.0

    SECTION = "environment"

    @classmethod
    def from_section(cls, sec) -> "Environment":
        return environment_from_section(sec)

    @classmethod
    def from_json(cls, doc, file, key: str = "environment") -> "Environment":
        return environment_from_json(doc, file, key)

    def check(self, file, prefix: str = "") -> None:
        _checked(file, prefix, self.gravity_m_per_s2, self.robot_density_kg_per_m3, self.fluid_density_kg_per_m3)

    @property
    def active(self) -> bool:
        """Whether the net weight is not zero (gravity on, and densities that differ)."""
        return any(self.gravity_m_per_s2) and self.robot_density_kg_per_m3 != self.fluid_density_kg_per_m3

    def weight_N_per_m(self, diameter_m: float) -> np.ndarray:
        """w = (rho_robot - rho_fluid) pi d^2 / 4 g [N/m], world frame (zero when left out)."""
        if not self.active:
            return np.zeros(3)
        area = math.pi * diameter_m**2 / 4.0
        return (self.robot_density_kg_per_m3 - self.fluid_density_kg_per_m3) * area * np.asarray(
            self.gravity_m_per_s2, dtype=float)

    def to_json(self) -> dict:
        return {"gravity_m_per_s2": [float(g) for g in self.gravity_m_per_s2],
                "robot_density_kg_per_m3": float(self.robot_density_kg_per_m3),
                "fluid_density_kg_per_m3": float(self.fluid_density_kg_per_m3)}


NONE = Environment()


def _checked(file, prefix: str, gravity, robot_density, fluid_density) -> Environment:
    g = check_array(gravity, file, f"{prefix}gravity_m_per_s2", (3,), min=-GRAVITY_MAX, max=GRAVITY_MAX)
    rho_r = check_number(robot_density, file, f"{prefix}robot_density_kg_per_m3", min=0, min_exclusive=True,
                         max=DENSITY_MAX)
    rho_f = check_number(fluid_density, file, f"{prefix}fluid_density_kg_per_m3", min=0, max=DENSITY_MAX)
    return Environment(tuple(float(x) for x in g), float(rho_r), float(rho_f))


def environment_from_section(sec) -> Environment:
    """``[environment]`` of a problem (a :class:`mcr_opt.fileio.Section`; an absent table
    is empty): every key optional, defaults gravity [0, 0, 0], robot 1870, fluid 0."""
    env = _checked(sec.file, sec.prefix, sec.raw("gravity_m_per_s2", [0.0, 0.0, 0.0]),
                   sec.raw("robot_density_kg_per_m3", ROBOT_DENSITY), sec.raw("fluid_density_kg_per_m3", 0.0))
    sec.finish()
    return env


def environment_from_json(doc, file, key: str = "environment") -> Environment:
    """The ``environment`` object of a solution (or of an ``--environment`` file): absent
    or null is no gravity; present, its three keys are required."""
    table = doc.get(key) if isinstance(doc, dict) else None
    if table is None:
        return NONE
    if not isinstance(table, dict):
        raise InputError(file, key, "must be an object with " + ", ".join(KEYS))
    for name in table:
        if name not in KEYS:
            raise InputError(file, f"{key}.{name}", "unknown key")
    for name in KEYS:
        if name not in table:
            raise InputError(file, f"{key}.{name}", "is required")
    return _checked(file, f"{key}.", table["gravity_m_per_s2"], table["robot_density_kg_per_m3"],
                    table["fluid_density_kg_per_m3"])
