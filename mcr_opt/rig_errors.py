"""How a real rig differs from the model: error classes, and the conditions they make.

A :class:`RigCondition` is one way the rig can be: the field the coils really make for a
commanded field ``B`` (world = coil frame) is ``gain * R_mis @ B + offset``, the robot's
moduli are ``stiffness_scale`` times the design's, and within a 1 mm row the rig either
sets the new field first and then advances (CONTRACTS 6, ``advance_first = False``) or the
other way round. ``imperfection_rad`` gives every emerging segment a small random
starting angle (seeded, all three axes): a real robot is never perfectly straight, and a
symmetric fold can hide from a perfect one.

An error *class* (``[robust]`` key) has a size and makes its corner scenarios (one error
at a time, both signs) and random draws within its size (for Monte-Carlo checks). Adding
a class means adding one subclass of :class:`RigErrorClass` here; the registry
:data:`ERROR_CLASSES` is what the problem reader and every consumer look up.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, replace

import numpy as np

from .errors import InputError

MT = 1e-3


def _rot_xy(ax_rad: float, ay_rad: float) -> np.ndarray:
    """Rotation of the coil frame about world x, then world y (small misalignment)."""
    cx, sx, cy, sy = np.cos(ax_rad), np.sin(ax_rad), np.cos(ay_rad), np.sin(ay_rad)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    return ry @ rx


@dataclass(frozen=True)
class RigCondition:
    """One way the rig differs from the model (all fields default to the nominal rig)."""

    label: str = "nominal"
    field_offset_T: tuple = (0.0, 0.0, 0.0)  # stray field, world frame
    gain: float = 1.0  # coils make gain x the commanded field
    misalignment_rad: tuple = (0.0, 0.0)  # coil frame rotated about world x, then y
    stiffness_scale: float = 1.0  # robot moduli / design moduli
    advance_first: bool = False  # within a row: advance, then the new field
    imperfection_rad: float = 0.0  # std of random starting angles of emerging segments
    imperfection_seed: int = 0

    @property
    def field_matrix(self) -> np.ndarray:
        """A with B_real = A @ B_commanded + offset."""
        return self.gain * _rot_xy(*self.misalignment_rad)

    def applied_field(self, B_commanded_T) -> np.ndarray:
        """The field the coils really make for a commanded world field."""
        return self.field_matrix @ np.asarray(B_commanded_T, dtype=float) + np.asarray(self.field_offset_T)

    @property
    def is_nominal(self) -> bool:
        return self == RigCondition(label=self.label)

    def to_json(self) -> dict:
        return {"label": self.label, "field_offset_T": list(self.field_offset_T), "gain": self.gain,
                "misalignment_rad": list(self.misalignment_rad), "stiffness_scale": self.stiffness_scale,
                "advance_first": self.advance_first, "imperfection_rad": self.imperfection_rad,
                "imperfection_seed": self.imperfection_seed}

    @classmethod
    def from_json(cls, d: dict) -> "RigCondition":
        return cls(str(d.get("label", "")), tuple(d.get("field_offset_T", (0, 0, 0))), float(d.get("gain", 1.0)),
                   tuple(d.get("misalignment_rad", (0, 0))), float(d.get("stiffness_scale", 1.0)),
                   bool(d.get("advance_first", False)), float(d.get("imperfection_rad", 0.0)),
                   int(d.get("imperfection_seed", 0)))


NOMINAL = RigCondition()


class RigErrorClass(ABC):
    """One kind of rig error with a size (the ``[robust]`` key and its unit)."""

    key: str = ""  # the [robust] key
    unit: str = ""
    max_size: float = np.inf  # a size beyond this is not a real rig

    def __init__(self, size: float):
        self.size = float(size)

    @abstractmethod
    def scenarios(self) -> list[RigCondition]:
        """Corner cases: this error alone at its full size, each sign / axis."""

    @abstractmethod
    def draw(self, rng: np.random.Generator) -> dict:
        """RigCondition fields for one random draw within the size (uniform)."""

    def describe(self) -> str:
        return f"{self.key} = {self.size:g}{(' ' + self.unit) if self.unit else ''}"


class StrayField(RigErrorClass):
    """A constant stray field (or coil offset) of up to ``size`` mT on each axis."""

    key, unit, max_size = "stray_field_mT", "mT", 50.0

    def scenarios(self):
        out = []
        for axis, name in enumerate("xyz"):
            for sign in (1, -1):
                b = [0.0, 0.0, 0.0]
                b[axis] = sign * self.size * MT
                out.append(RigCondition(label=f"stray {'+' if sign > 0 else '-'}{self.size:g} mT {name}",
                                        field_offset_T=tuple(b)))
        return out

    def draw(self, rng):
        return {"field_offset_T": tuple(float(x) for x in rng.uniform(-1, 1, 3) * self.size * MT)}


class CoilGain(RigErrorClass):
    """A coil gain error: the coils make (1 +- size) x the commanded field."""

    key, unit, max_size = "gain", "", 0.5

    def scenarios(self):
        return [RigCondition(label=f"gain {'+' if s > 0 else '-'}{100 * self.size:g} %", gain=1 + s * self.size)
                for s in (1, -1)]

    def draw(self, rng):
        return {"gain": float(1 + rng.uniform(-1, 1) * self.size)}


class Misalignment(RigErrorClass):
    """The coil frame rotated by up to ``size`` deg about the axes across the insertion."""

    key, unit, max_size = "misalignment_deg", "deg", 20.0

    def scenarios(self):
        a = np.radians(self.size)
        out = []
        for axis, name in enumerate("xy"):
            for sign in (1, -1):
                ang = [0.0, 0.0]
                ang[axis] = sign * a
                out.append(RigCondition(label=f"misaligned {'+' if sign > 0 else '-'}{self.size:g} deg about {name}",
                                        misalignment_rad=tuple(ang)))
        return out

    def draw(self, rng):
        return {"misalignment_rad": tuple(float(x) for x in rng.uniform(-1, 1, 2) * np.radians(self.size))}


class Stiffness(RigErrorClass):
    """The robot's moduli (1 +- size) x the design's (specimen to specimen)."""

    key, unit, max_size = "stiffness", "", 0.5

    def scenarios(self):
        return [RigCondition(label=f"stiffness {'+' if s > 0 else '-'}{100 * self.size:g} %",
                             stiffness_scale=1 + s * self.size) for s in (1, -1)]

    def draw(self, rng):
        return {"stiffness_scale": float(1 + rng.uniform(-1, 1) * self.size)}


class RowOrder(RigErrorClass):
    """Within a row, the advance before the field change (size 1 = include that order)."""

    key, unit, max_size = "advance_first", "", 1.0

    def scenarios(self):
        return [RigCondition(label="advance first", advance_first=True)] if self.size else []

    def draw(self, rng):
        return {"advance_first": bool(self.size and rng.random() < 0.5)}


class Imperfection(RigErrorClass):
    """Random starting angles (std ``size`` deg, all axes) of every emerging segment."""

    key, unit, max_size = "imperfection_deg", "deg", 5.0

    def scenarios(self):
        return [RigCondition(label=f"imperfect {self.size:g} deg (seed {s})", imperfection_rad=float(np.radians(self.size)),
                             imperfection_seed=s) for s in (1, 2)] if self.size else []

    def draw(self, rng):
        return {"imperfection_rad": float(np.radians(self.size)), "imperfection_seed": int(rng.integers(1, 2**31))}


ERROR_CLASSES: dict[str, type[RigErrorClass]] = {
    c.key: c for c in (StrayField, CoilGain, Misalignment, Stiffness, RowOrder, Imperfection)}

OBJECTIVES = ("worst", "mean", "quantile")


def aggregate(errors_mm, objective: str, quantile: float = 0.9) -> float:
    """The robust objective over scenario errors: worst, mean or a quantile."""
    e = np.asarray(errors_mm, dtype=float)
    if objective == "worst":
        return float(np.max(e))
    if objective == "mean":
        return float(np.mean(e))
    return float(np.quantile(e, quantile))


@dataclass(frozen=True)
class RobustSpec:
    """The ``[robust]`` table: the error classes designed against, and how to aggregate."""

    classes: tuple  # RigErrorClass instances
    objective: str = "worst"
    quantile: float = 0.9
    monte_carlo: int = 200  # draws of the robustness report
    seed: int = 0

    def scenarios(self, include_nominal: bool = True) -> list[RigCondition]:
        """Nominal, then every class's corner scenarios (one error at a time)."""
        out = [NOMINAL] if include_nominal else []
        for c in self.classes:
            out += c.scenarios()
        return out

    def draws(self, n: int | None = None, seed: int | None = None) -> list[RigCondition]:
        """Monte-Carlo conditions: every class drawn at once, uniformly within its size."""
        rng = np.random.default_rng(self.seed if seed is None else seed)
        out = []
        for i in range(self.monte_carlo if n is None else n):
            fields: dict = {}
            for c in self.classes:
                fields.update(c.draw(rng))
            out.append(replace(NOMINAL, label=f"draw {i}", **fields))
        return out

    def to_json(self) -> dict:
        return {"classes": {c.key: c.size for c in self.classes}, "objective": self.objective,
                "quantile": self.quantile, "monte_carlo": self.monte_carlo, "seed": self.seed}


def robust_spec_from_section(sec, present: bool | None = None) -> RobustSpec | None:
    """Read and check a ``[robust]`` table (a :class:`mcr_opt.fileio.Section`).

    Keys: one per error class (``stray_field_mT``, ``gain``, ``misalignment_deg``,
    ``stiffness``, ``advance_first`` (true/false), ``imperfection_deg``), and
    ``objective`` (worst | mean | quantile), ``quantile``, ``monte_carlo``, ``seed``.
    An absent table (``present`` False) gives None; an empty one, or one with only zero
    sizes, is an error. ``present`` defaults to "the table has keys".
    """
    table = sec.table
    if present is None:
        present = bool(table)
    if not present:
        return None
    if not table:
        raise InputError(sec.file, sec.prefix.rstrip(".") or "robust",
                         f"is empty: name at least one error class ({', '.join(ERROR_CLASSES)}) or remove the table")
    classes = []
    for key, cls in ERROR_CLASSES.items():
        if not sec.has(key):
            continue
        if cls is RowOrder:
            raw = sec.raw(key)
            if not isinstance(raw, bool):
                raise sec.error(key, f"must be true or false, got {raw!r}")
            size = 1.0 if raw else 0.0
        else:
            size = sec.number(key, min=0, max=cls.max_size)
        if size > 0:
            classes.append(cls(size))
    objective = sec.string("objective", "worst", choices=OBJECTIVES)
    quantile = sec.number("quantile", 0.9, min=0.5, max=1.0)
    monte_carlo = int(sec.number("monte_carlo", 200, integer=True, min=1, max=100000))
    seed = int(sec.number("seed", 0, integer=True, min=0))
    sec.finish()
    if not classes:
        raise sec.error(next(iter(table)), "no error class with a size > 0: name at least one of "
                        f"{', '.join(ERROR_CLASSES)}")
    return RobustSpec(tuple(classes), objective, quantile, monte_carlo, seed)
