"""How a real rig differs from the model: error classes, and the conditions they make.

A :class:`RigCondition` is one way the rig can be: the field the coils really make for a
commanded field ``B`` (world = coil frame) is ``gain * R_mis @ B + offset``, the robot's
moduli are ``stiffness_scale`` times the design's, and within a 1 mm row the rig either
sets the new field first and then advances (docs/conventions.md, ``advance_first = False``) or the
other way round. ``imperfection_rad`` gives every emerging segment a small random
starting angle (seeded, all three axes): a real robot is never perfectly straight, and a
symmetric fold can hide from a perfect one.
The robot may not be the one designed: each link's magnetization is turned by
``magnetization_turn_rad`` about a seeded random axis normal to it, and its moment scaled
by a seeded factor within ``1 +- magnetization_scale`` (the fabrication tolerance of the
magnetizing step; :func:`built_directions`). The insertion point may not be where the model puts it: ``base_offset_m`` moves it and
``base_rotation_rad`` turns the insertion direction (both in the nominal base frame, see
:func:`base_pose_matrix`); the replay sees a robot whose base frame is
:meth:`RigCondition.placed` (the tracker and the path stay in the nominal frame, as a
calibrated camera reports them). A uniform field cannot move the base: a design can
only bend the robot back toward the path from where it really enters.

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
from .model import skew

MT = 1e-3


def _rot_xy(ax_rad: float, ay_rad: float) -> np.ndarray:
    """Rotation of the coil frame about world x, then world y (small misalignment)."""
    cx, sx, cy, sy = np.cos(ax_rad), np.sin(ax_rad), np.cos(ay_rad), np.sin(ay_rad)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    return ry @ rx


def base_pose_matrix(angles_rad) -> np.ndarray:
    """R_err of a base rotation (ax, ay, az): about the nominal base frame's x, then y,
    then z (``Rz @ Ry @ Rx``); the robot's true base frame is ``R0 @ R_err``."""
    ax, ay, az = (float(a) for a in angles_rad)
    cz, sz = np.cos(az), np.sin(az)
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ _rot_xy(ax, ay)


def base_pose_angles(R_err) -> np.ndarray:
    """(ax, ay, az) of :func:`base_pose_matrix` (its inverse, for |ay| < 90 deg)."""
    R = np.asarray(R_err, dtype=float)
    return np.array([np.arctan2(R[2, 1], R[2, 2]), -np.arcsin(np.clip(R[2, 0], -1.0, 1.0)),
                     np.arctan2(R[1, 0], R[0, 0])])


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
    base_offset_m: tuple = (0.0, 0.0, 0.0)  # insertion point moved, nominal base frame
    base_rotation_rad: tuple = (0.0, 0.0, 0.0)  # insertion direction turned (base_pose_matrix)
    magnetization_turn_rad: float = 0.0  # each link's moment turned by this about a seeded axis normal to it
    magnetization_scale: float = 0.0  # each link's moment x a seeded factor in [1 - s, 1 + s]
    magnetization_seed: int = 0

    @property
    def has_base_pose(self) -> bool:
        return bool(np.any(self.base_offset_m) or np.any(self.base_rotation_rad))

    @property
    def has_fabrication_error(self) -> bool:
        return bool(self.magnetization_turn_rad or self.magnetization_scale)

    def built(self, n_links: int) -> "FabricationError":
        """The seeded per-link turn axes and moment factors of this condition's robot."""
        return FabricationError.seeded(n_links, self.magnetization_turn_rad, self.magnetization_scale,
                                       self.magnetization_seed)

    def placed(self, design):
        """``(design as the robot really is and sits, this condition without what that applied)``.

        ``design`` is anything with ``base_rotation``, ``base_origin_m`` and
        ``moments_body_Am2`` (a :class:`~mcr_opt.replay.chain.ChainDesign`): its true base
        frame is ``R0 @ R_err`` at ``origin + R0 @ offset``, and its moments are as built
        (:meth:`built`). Replay the returned pair: the base pose and the fabrication error
        are then applied exactly once, whether or not the replay applies them itself."""
        rest = replace(self, base_offset_m=(0.0, 0.0, 0.0), base_rotation_rad=(0.0, 0.0, 0.0),
                       magnetization_turn_rad=0.0, magnetization_scale=0.0, magnetization_seed=0)
        if self.has_fabrication_error:
            m = np.asarray(design.moments_body_Am2, dtype=float)
            design = replace(design, moments_body_Am2=self.built(len(m)).moments(m))
        if not self.has_base_pose:
            return design, rest
        R0 = np.asarray(design.base_rotation, dtype=float)
        origin = np.asarray(design.base_origin_m, dtype=float) + R0 @ np.asarray(self.base_offset_m, dtype=float)
        return replace(design, base_rotation=R0 @ base_pose_matrix(self.base_rotation_rad), base_origin_m=origin), rest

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
                "imperfection_seed": self.imperfection_seed, "base_offset_m": list(self.base_offset_m),
                "base_rotation_rad": list(self.base_rotation_rad),
                "magnetization_turn_rad": self.magnetization_turn_rad, "magnetization_scale": self.magnetization_scale,
                "magnetization_seed": self.magnetization_seed}

    @classmethod
    def from_json(cls, d: dict) -> "RigCondition":
        return cls(str(d.get("label", "")), tuple(d.get("field_offset_T", (0, 0, 0))), float(d.get("gain", 1.0)),
                   tuple(d.get("misalignment_rad", (0, 0))), float(d.get("stiffness_scale", 1.0)),
                   bool(d.get("advance_first", False)), float(d.get("imperfection_rad", 0.0)),
                   int(d.get("imperfection_seed", 0)), tuple(d.get("base_offset_m", (0, 0, 0))),
                   tuple(d.get("base_rotation_rad", (0, 0, 0))), float(d.get("magnetization_turn_rad", 0.0)),
                   float(d.get("magnetization_scale", 0.0)), int(d.get("magnetization_seed", 0)))


@dataclass(frozen=True)
class FabricationError:
    """How a built robot's link moments differ from the design's: link i's moment is turned
    by ``turn_rad`` about the axis normal to it nearest ``axes[i]`` (a seeded random
    vector) and scaled by ``factors[i]``. With u a link's designed unit direction and
    v = (a x u) / |a x u|, the built direction is ``cos(turn) u + sin(turn) v``: smooth in
    u wherever a is not along u, so a design can be differentiated through it
    (:meth:`direction_jacobian`)."""

    turn_rad: float
    axes: np.ndarray  # (N, 3) seeded random vectors
    factors: np.ndarray  # (N,)

    @classmethod
    def seeded(cls, n_links: int, turn_rad: float, scale: float, seed: int) -> "FabricationError":
        # axes first, then the factors, both always drawn: the same seed gives the same
        # axes whatever the sizes
        rng = np.random.default_rng([int(seed), 0x6D61_676E])
        axes = rng.normal(size=(n_links, 3))
        factors = 1.0 + float(scale) * rng.uniform(-1.0, 1.0, n_links)
        return cls(float(turn_rad), axes, factors)

    def _normals(self, u):
        w = np.cross(self.axes, u)
        return w / np.linalg.norm(w, axis=1, keepdims=True), w

    def directions(self, u) -> np.ndarray:
        """(N, 3) built unit directions of designed unit directions ``u`` (N, 3)."""
        u = np.asarray(u, dtype=float)
        v, _ = self._normals(u)
        return np.cos(self.turn_rad) * u + np.sin(self.turn_rad) * v

    def direction_jacobian(self, u) -> np.ndarray:
        """(N, 3, 3): d(built direction i) / d(u_i), u held as given (not renormalised)."""
        u = np.asarray(u, dtype=float)
        v, w = self._normals(u)
        norm = np.linalg.norm(w, axis=1)
        cross = np.array([skew(a) for a in self.axes])  # d(a x u)/du = [a]_x
        proj = np.eye(3) - v[:, :, None] * v[:, None, :]
        return (np.cos(self.turn_rad) * np.eye(3) + np.sin(self.turn_rad) * proj @ cross / norm[:, None, None])

    def moments(self, moments_Am2) -> np.ndarray:
        """(N, 3) built moments of designed moments (direction turned, magnitude scaled)."""
        m = np.asarray(moments_Am2, dtype=float)
        size = np.linalg.norm(m, axis=1, keepdims=True)
        u = np.divide(m, size, out=np.zeros_like(m), where=size > 0)
        return self.directions(u) * size * self.factors[:, None]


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


def _corners(n_axes: int, value: float):
    """(axis name, sign "+"/"-", vector with +-value on that axis alone) per axis and sign."""
    for axis, name in enumerate("xyz"[:n_axes]):
        for sign in (1, -1):
            v = [0.0] * n_axes
            v[axis] = sign * value
            yield name, "+" if sign > 0 else "-", tuple(v)


class StrayField(RigErrorClass):
    """A constant stray field (or coil offset) of up to ``size`` mT on each axis."""

    key, unit, max_size = "stray_field_mT", "mT", 50.0

    def scenarios(self):
        return [RigCondition(label=f"stray {sign}{self.size:g} mT {name}", field_offset_T=b)
                for name, sign, b in _corners(3, self.size * MT)]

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
        return [RigCondition(label=f"misaligned {sign}{self.size:g} deg about {name}", misalignment_rad=ang)
                for name, sign, ang in _corners(2, float(np.radians(self.size)))]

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


class BaseOffset(RigErrorClass):
    """The insertion point up to ``size`` mm off along each base axis (x, y across the
    insertion, z along it: the robot enters deeper or shallower)."""

    key, unit, max_size = "base_offset_mm", "mm", 10.0

    def scenarios(self):
        return [RigCondition(label=f"insertion point {sign}{self.size:g} mm {name}", base_offset_m=o)
                for name, sign, o in _corners(3, self.size * 1e-3)]

    def draw(self, rng):
        return {"base_offset_m": tuple(float(x) for x in rng.uniform(-1, 1, 3) * self.size * 1e-3)}


class BaseRotation(RigErrorClass):
    """The insertion direction turned by up to ``size`` deg about each base axis (x, y
    tilt it; z rolls the robot about it)."""

    key, unit, max_size = "base_rotation_deg", "deg", 20.0

    def scenarios(self):
        return [RigCondition(label=f"insertion direction {sign}{self.size:g} deg about {name}", base_rotation_rad=w)
                for name, sign, w in _corners(3, float(np.radians(self.size)))]

    def draw(self, rng):
        return {"base_rotation_rad": tuple(float(x) for x in rng.uniform(-1, 1, 3) * np.radians(self.size))}


# Seeded robots a fabrication class is designed and judged against: a robot's turn axes
# and factors are random, so its corners are a few seeded robots at the full size.
FABRICATION_ROBOTS = 4


class MagnetizationTurn(RigErrorClass):
    """Each link's magnetization turned by ``size`` deg about a random axis normal to it
    (the orientation tolerance of magnetized parts and of a magnetizing tray)."""

    key, unit, max_size = "magnetization_deg", "deg", 30.0

    def scenarios(self):
        return [RigCondition(label=f"magnetization turned {self.size:g} deg (robot {s})",
                             magnetization_turn_rad=float(np.radians(self.size)), magnetization_seed=s)
                for s in range(1, FABRICATION_ROBOTS + 1)]

    def draw(self, rng):
        return {"magnetization_turn_rad": float(np.radians(self.size)),
                "magnetization_seed": int(rng.integers(1, 2**31))}


class MagnetizationScale(RigErrorClass):
    """Each link's moment scaled by a random factor within 1 +- ``size`` (the doping and
    the magnetizing field vary from link to link)."""

    key, unit, max_size = "magnetization_scale", "", 0.5

    def scenarios(self):
        return [RigCondition(label=f"moments +-{100 * self.size:g} % (robot {s})", magnetization_scale=self.size,
                             magnetization_seed=s) for s in range(1, FABRICATION_ROBOTS + 1)]

    def draw(self, rng):
        return {"magnetization_scale": self.size, "magnetization_seed": int(rng.integers(1, 2**31))}


ERROR_CLASSES: dict[str, type[RigErrorClass]] = {
    c.key: c for c in (StrayField, CoilGain, Misalignment, Stiffness, RowOrder, Imperfection, BaseOffset,
                       BaseRotation, MagnetizationTurn, MagnetizationScale)}


class RobustObjective(ABC):
    """How the errors of several rig conditions become one design objective.

    ``value`` aggregates measured errors (reports); ``epigraph`` states the same thing as
    smooth NLP pieces over per-condition costs ``E`` (CasADi expressions or numbers):
    it returns (objective, constraints as (expr, lower, upper), new variables as (symbol,
    lower, upper, start)), using ``sym(name, n)`` to make variables.
    """

    name = ""

    def __init__(self, quantile: float = 0.9):
        self.quantile = quantile

    @abstractmethod
    def value(self, errors) -> float:
        """The aggregate of measured errors."""

    @abstractmethod
    def epigraph(self, E: list, sym):
        """(f, constraints, variables) of the NLP form over costs E."""


class WorstCase(RobustObjective):
    """min max_s E_s, as min tau s.t. E_s <= tau."""

    name = "worst"

    def value(self, errors):
        return float(np.max(errors))

    def epigraph(self, E, sym):
        tau = sym("tau", 1)
        return tau, [(e - tau, -np.inf, 0.0) for e in E], [(tau, 0.0, np.inf, 1.0)]


class Mean(RobustObjective):
    """min mean_s E_s."""

    name = "mean"

    def value(self, errors):
        return float(np.mean(errors))

    def epigraph(self, E, sym):
        return sum(E) / len(E), [], []


class Quantile(RobustObjective):
    """The ``quantile`` of the errors; designed through its conditional value at risk
    (mean of the worst 1 - q share, Rockafellar-Uryasev), a smooth upper bound on it:
    min z + sum_s s_s / ((1 - q) K), s_s >= E_s - z, s_s >= 0."""

    name = "quantile"

    def value(self, errors):
        return float(np.quantile(np.asarray(errors, dtype=float), self.quantile))

    def epigraph(self, E, sym):
        K = len(E)
        z, s = sym("z", 1), sym("s", K)
        f = z + sum(s[i] for i in range(K)) / max((1 - self.quantile) * K, 1.0)
        cons = [(s[i] - E[i] + z, 0.0, np.inf) for i in range(K)]
        return f, cons, [(z, -np.inf, np.inf, 0.0), (s, 0.0, np.inf, 1.0)]


OBJECTIVES: dict[str, type[RobustObjective]] = {c.name: c for c in (WorstCase, Mean, Quantile)}


def aggregate(errors_mm, objective: str, quantile: float = 0.9) -> float:
    """The robust objective over scenario errors: worst, mean or a quantile."""
    return OBJECTIVES[objective](quantile).value(errors_mm)


@dataclass(frozen=True)
class RobustSpec:
    """The ``[robust]`` table: the error classes designed against, and how to aggregate."""

    classes: tuple  # RigErrorClass instances
    objective: str = "worst"
    quantile: float = 0.9
    monte_carlo: int = 200  # draws of the robustness report
    seed: int = 0
    # False for the default table a problem without [robust] is designed against
    declared: bool = True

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

    @property
    def robust_objective(self) -> RobustObjective:
        return OBJECTIVES[self.objective](self.quantile)

    def to_json(self) -> dict:
        return {"classes": {c.key: c.size for c in self.classes}, "objective": self.objective,
                "quantile": self.quantile, "monte_carlo": self.monte_carlo, "seed": self.seed,
                "declared": self.declared}


def robust_spec_from_section(sec, present: bool | None = None) -> RobustSpec | None:
    """Read and check a ``[robust]`` table (a :class:`mcr_opt.fileio.Section`).

    Keys: one per error class (``stray_field_mT``, ``gain``, ``misalignment_deg``,
    ``stiffness``, ``advance_first`` (true/false), ``imperfection_deg``, ``base_offset_mm``,
    ``base_rotation_deg``, ``magnetization_deg``, ``magnetization_scale``), and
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


# ----------------------------------------------------------------------------- defaults
# The rig errors a design is judged against when nobody declared any (docs/findings.md, second branch): what a
# Helmholtz rig of this kind really has. The one place this default lives.
DEFAULT_ROBUST: dict = {"stray_field_mT": 0.5, "gain": 0.05, "misalignment_deg": 2.0, "stiffness": 0.10,
                        "advance_first": True}


def robust_spec_from_sizes(sizes: dict, file="<robust>", key: str = "robust", **options) -> RobustSpec:
    """A spec from ``{class key: size}`` (``advance_first``: true/false), checked like the
    ``[robust]`` table: unknown keys and out-of-range sizes raise :class:`InputError`
    naming ``file`` and ``key.<class>``. ``options`` are the other :class:`RobustSpec`
    fields (objective, quantile, monte_carlo, seed)."""
    from .fileio import Section

    return robust_spec_from_section(Section(file, {**sizes, **options}, f"{key}."), present=True)


def default_robust_spec() -> RobustSpec:
    """:data:`DEFAULT_ROBUST` as a spec (``declared`` False: nobody wrote it down)."""
    return replace(robust_spec_from_sizes(DEFAULT_ROBUST, "<default>"), declared=False)


def _sizes_of_scenarios(conditions: list[RigCondition]) -> dict:
    """The smallest class sizes that contain every given scenario (for draws when a
    solution lists its scenarios but not its classes)."""
    sizes = {"stray_field_mT": max((float(np.max(np.abs(c.field_offset_T))) / MT for c in conditions), default=0.0),
             "gain": max((abs(c.gain - 1.0) for c in conditions), default=0.0),
             "misalignment_deg": max((float(np.degrees(np.max(np.abs(c.misalignment_rad)))) for c in conditions),
                                     default=0.0),
             "stiffness": max((abs(c.stiffness_scale - 1.0) for c in conditions), default=0.0),
             "advance_first": any(c.advance_first for c in conditions),
             "imperfection_deg": max((float(np.degrees(c.imperfection_rad)) for c in conditions), default=0.0),
             "base_offset_mm": max((float(np.max(np.abs(c.base_offset_m))) * 1e3 for c in conditions), default=0.0),
             "base_rotation_deg": max((float(np.degrees(np.max(np.abs(c.base_rotation_rad)))) for c in conditions),
                                      default=0.0),
             "magnetization_deg": max((float(np.degrees(c.magnetization_turn_rad)) for c in conditions), default=0.0),
             "magnetization_scale": max((c.magnetization_scale for c in conditions), default=0.0)}
    return {k: (v if isinstance(v, bool) else float(f"{v:.12g}")) for k, v in sizes.items() if v}


def robust_spec_from_json(obj, file="<json>", key: str = "design.robust"):
    """Read a spec written into a JSON file (a solution's ``design.robust``), tolerantly.

    Accepts what :meth:`RobustSpec.to_json` writes (``{"classes": {...}, "objective": ...}``),
    docs/file-formats.md's ``{"scenarios": [RigCondition.to_json(), ...], ...}``, or both, plus any
    other keys (``worst_mm``, ...), which are ignored. Returns ``(spec, scenarios)``:
    ``scenarios`` is the listed conditions (None when the object lists none: then the
    spec's own corner scenarios apply). Without ``classes`` the classes are the smallest
    that contain the listed scenarios. ``None`` (or absent) gives ``(None, None)``; a value
    that is there but malformed raises :class:`InputError` naming ``file`` and the key.
    """
    if obj is None:
        return None, None
    if not isinstance(obj, dict):
        raise InputError(file, key, f"must be an object or null, got {type(obj).__name__}")
    classes = obj.get("classes")
    if classes is not None and not isinstance(classes, dict):
        raise InputError(file, f"{key}.classes", "must be an object {class key: size}")
    scenarios = None
    raw = obj.get("scenarios")
    if raw is not None and not isinstance(raw, list):
        raise InputError(file, f"{key}.scenarios", "must be a list of rig conditions")
    if raw is not None and not (classes and not all(isinstance(c, dict) for c in raw)):
        # a list of conditions; one that is not (labels, say) is ignored when the classes
        # say what to run, since the classes make the same corner scenarios
        scenarios = [_condition_from_json(c, file, f"{key}.scenarios[{i}]") for i, c in enumerate(raw)]
    options = {k: obj[k] for k in ("objective", "quantile", "monte_carlo", "seed") if obj.get(k) is not None}
    declared = obj.get("declared", True)
    if not isinstance(declared, bool):
        raise InputError(file, f"{key}.declared", f"must be true or false, got {declared!r}")
    if classes:
        sizes = {k: (bool(v) if k == RowOrder.key and isinstance(v, (int, float)) else v) for k, v in classes.items()}
        return replace(_spec_renaming_keys(sizes, options, file, key), declared=declared), scenarios
    if scenarios is not None:
        sizes = _sizes_of_scenarios(scenarios) or dict(DEFAULT_ROBUST)  # only the nominal listed
        return replace(_spec_renaming_keys(sizes, options, file, key), declared=declared), scenarios
    raise InputError(file, key, "names neither classes nor scenarios")


def _spec_renaming_keys(sizes: dict, options: dict, file, key: str) -> RobustSpec:
    """:func:`robust_spec_from_sizes`, with an error named where it is in the JSON object
    (``key.classes.<class>`` for a size, ``key.<option>`` for an option)."""
    try:
        return robust_spec_from_sizes(sizes, file, key, **options)
    except InputError as exc:
        name = exc.key.rsplit(".", 1)[-1]
        where = f"{key}.{name}" if name in options else f"{key}.classes.{name}"
        raise InputError(file, where, exc.message) from None


def _condition_from_json(c, file, key: str) -> RigCondition:
    """One listed scenario (``RigCondition.to_json()``), checked; errors name ``key``."""
    if not isinstance(c, dict):
        raise InputError(file, key, "must be an object (a rig condition)")
    try:
        cond = RigCondition.from_json(c)
        offset = tuple(float(x) for x in cond.field_offset_T)
        mis = tuple(float(x) for x in cond.misalignment_rad)
        base_o = tuple(float(x) for x in cond.base_offset_m)
        base_r = tuple(float(x) for x in cond.base_rotation_rad)
        if len(offset) != 3 or len(mis) != 2 or len(base_o) != 3 or len(base_r) != 3:
            raise ValueError("field_offset_T, base_offset_m and base_rotation_rad need 3 values, misalignment_rad 2")
    except (TypeError, ValueError) as exc:
        raise InputError(file, key, f"is not a rig condition: {exc}") from None
    values = np.r_[offset, mis, base_o, base_r, cond.gain, cond.stiffness_scale, cond.imperfection_rad,
                   cond.magnetization_turn_rad, cond.magnetization_scale]
    if (not np.all(np.isfinite(values)) or cond.gain <= 0 or cond.stiffness_scale <= 0 or cond.imperfection_rad < 0
            or cond.magnetization_turn_rad < 0 or not 0 <= cond.magnetization_scale < 1):
        raise InputError(file, key, "needs finite values, gain and stiffness_scale > 0, imperfection_rad and "
                         "magnetization_turn_rad >= 0, magnetization_scale in [0, 1)")
    return replace(cond, field_offset_T=offset, misalignment_rad=mis, base_offset_m=base_o, base_rotation_rad=base_r)
