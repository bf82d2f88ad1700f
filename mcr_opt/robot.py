"""Robot geometry and material: joint stiffness and link moments (docs/conventions.md, paper Eq. 3)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .fileio import check_array, check_number
from .record import Record

# bounds of the lab-unit keys of [robot] (mcr_opt.problem's table)
N_LINKS = (1, 200)
LINK_LENGTH_MM = (0.1, 1000.0)
DIAMETER_MM = (0.05, 50.0)
MAGNETIZATION_KA_PER_M = 2000.0
MODULI_KPA = (0.1, 1e8)


def check_moduli(value, file, key, shape) -> np.ndarray:
    """Pseudo-moduli [kPa] within MODULI_KPA (0.1 kPa gel .. 100 GPa steel-like)."""
    return check_array(value, file, key, shape, min=MODULI_KPA[0], max=MODULI_KPA[1])


def second_moments(diameter_m: float) -> tuple[float, float, float]:
    """(Ix, Iy, Iz) of a solid round section: pi d^4/64 for bending, pi d^4/32 polar."""
    i_bend = math.pi * diameter_m**4 / 64.0
    return i_bend, i_bend, 2.0 * i_bend


def magnetized_area(diameter_m: float, core_diameter_m: float) -> float:
    """Cross-section that carries magnetization: the annulus outside the braid core."""
    return math.pi * (diameter_m**2 - core_diameter_m**2) / 4.0


@dataclass(frozen=True)
class Robot(Record):
    """A uniform braided MCR: N identical links of length l (SI units throughout).

    ``robot.replace(moduli_kPa=(500, 500, 5000))`` (or any field, SI or lab unit) is
    checked as the ``[robot]`` table of a problem file is (:meth:`from_lab`).
    """

    n_links: int
    link_length_m: float
    diameter_m: float
    core_diameter_m: float
    magnetization_A_per_m: float
    moduli_Pa: tuple[float, float, float]

    SECTION = "robot"
    LAB_UNITS = {"link_length_mm": ("link_length_m", 1e-3), "diameter_mm": ("diameter_m", 1e-3),
                 "core_diameter_mm": ("core_diameter_m", 1e-3),
                 "magnetization_kA_per_m": ("magnetization_A_per_m", 1e3), "moduli_kPa": ("moduli_Pa", 1e3)}

    @classmethod
    def from_lab(cls, file, prefix: str, n_links, link_length_mm, diameter_mm, core_diameter_mm,
                 magnetization_kA_per_m, moduli_kPa) -> "Robot":
        """The robot of ``[robot]``'s lab-unit values, each checked (InputError names
        ``prefix + key``): the one check of a problem file's table and of :meth:`replace`."""
        def key(name):
            return prefix + name

        n = int(check_number(n_links, file, key("n_links"), integer=True, min=N_LINKS[0], max=N_LINKS[1]))
        link = check_number(link_length_mm, file, key("link_length_mm"), min=LINK_LENGTH_MM[0],
                            max=LINK_LENGTH_MM[1])
        d = check_number(diameter_mm, file, key("diameter_mm"), min=DIAMETER_MM[0], max=DIAMETER_MM[1])
        core = check_number(core_diameter_mm, file, key("core_diameter_mm"), min=0)
        if core >= d:
            from .errors import InputError

            raise InputError(file, key("core_diameter_mm"), f"must be smaller than diameter_mm ({d:g})")
        magnet = check_number(magnetization_kA_per_m, file, key("magnetization_kA_per_m"), min=0,
                              min_exclusive=True, max=MAGNETIZATION_KA_PER_M)
        moduli = check_moduli(list(moduli_kPa), file, key("moduli_kPa"), (3,))
        return cls(n, link * 1e-3, d * 1e-3, core * 1e-3, magnet * 1e3, tuple(float(x) * 1e3 for x in moduli))

    @classmethod
    def from_section(cls, sec, resolve_material=None) -> "Robot":
        """``[robot]`` of a problem (a :class:`mcr_opt.fileio.Section`): geometry,
        magnetization and moduli, inline or from a material file. ``resolve_material(file,
        group, problem file, key) -> (Ex, Ey, Ez) kPa`` reads a ``material`` reference
        (:func:`mcr_opt.problem_reader.material_moduli_kPa`); without it one is refused."""
        from pathlib import Path

        values = {name: sec.raw(name, required=True)
                  for name in ("n_links", "link_length_mm", "diameter_mm", "magnetization_kA_per_m")}
        values["core_diameter_mm"] = core_mm = sec.raw("core_diameter_mm", 0.0)
        has_moduli, has_material = sec.has("moduli_kPa"), sec.has("material")
        if has_moduli == has_material:
            raise sec.error("moduli_kPa", "give exactly one of moduli_kPa or material")
        if has_moduli:
            moduli_kPa = check_moduli(sec.raw("moduli_kPa"), sec.file, sec.key("moduli_kPa"), (3,))
        else:
            material = sec.string("material")
            default_group = "reinforced" if isinstance(core_mm, (int, float)) and core_mm > 0 else "unreinforced"
            group = sec.string("material_group", default_group)
            if resolve_material is None:
                raise sec.error("material", "this reader cannot resolve material files "
                                "(use mcr_opt.problem_reader.load_problem)")
            problem_file = Path(sec.file)
            moduli_kPa = resolve_material(problem_file.parent / material, group, problem_file, sec.key("material"))
            # a material file is input too: its moduli get the same range as inline ones
            moduli_kPa = check_moduli(list(moduli_kPa), problem_file, sec.key("material"), (3,))
        sec.finish()
        return cls.from_lab(sec.file, sec.prefix, moduli_kPa=tuple(moduli_kPa), **values)

    def lab(self) -> dict:
        """The ``[robot]`` values in the file's lab units."""
        return {"n_links": self.n_links, "link_length_mm": self.link_length_m * 1e3,
                "diameter_mm": self.diameter_m * 1e3, "core_diameter_mm": self.core_diameter_m * 1e3,
                "magnetization_kA_per_m": self.magnetization_A_per_m * 1e-3,
                "moduli_kPa": tuple(float(x) * 1e-3 for x in self.moduli_Pa)}

    def check(self, file, prefix: str = "") -> None:
        Robot.from_lab(file, prefix, **self.lab())

    def to_json(self) -> dict:
        """The solution's ``robot`` keys of this robot (SI; the magnetization is the design's)."""
        return {"n_links": self.n_links, "link_length_m": self.link_length_m, "diameter_m": self.diameter_m,
                "core_diameter_m": self.core_diameter_m, "magnetization_A_per_m": self.magnetization_A_per_m,
                "moduli_Pa": list(self.moduli_Pa), "joint_stiffness_Nm_per_rad": self.joint_stiffness_table}

    @property
    def moduli_kPa(self) -> tuple:
        return tuple(float(x) * 1e-3 for x in self.moduli_Pa)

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
