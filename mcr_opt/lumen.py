"""The lumen the robot travels in: a tube of varying radius around the desired path.

The lumen's centerline is the smooth curve through the path's link points
(``path.link_points_m``, origin first): on each link, the cubic Hermite curve between its
two ends with Catmull-Rom tangents (the chord of the two neighbours; at the two ends the
end link's own direction), sampled at ``SAMPLES_PER_LINK`` points per link. The duct is
smooth, the polyline of link points is not: a bending robot that follows the duct cuts
the polyline's corners by up to ~1 mm on these paths, and would be counted in contact
with walls that are not there. The radius is given per link point and interpolated
smoothly along the curve (``3 t^2 - 2 t^3`` between link points); past the last point
the duct goes on straight with the last
radius (and before the origin with the first), so a robot that overshoots its path is
not "in contact" with an end cap that the real duct does not have (docs/replay.md,
"Lumen and contact").

The distance of a point p from the path is its distance to the nearest point of that
sampled centerline; the lumen radius there is the radius interpolated at that nearest
point. For a robot of radius r the clearance at p is ``R(p) - d(p) - r`` (negative: the
robot's surface is beyond the wall by that much), and the penetration is its negative.
This module is numpy only; it knows no robot, replay or design (they call it).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .record import Record

MM = 1e-3
SAMPLES_PER_LINK = 10  # pieces of the sampled centerline per link (1 mm on 10 mm links; chord error < 0.02 mm here)


def smooth_centerline(link_points, radius, per_link: int = SAMPLES_PER_LINK):
    """(points (N per_link + 1, 3), radius at each): the C1 curve through the link points
    (cubic Hermite with Catmull-Rom tangents), the radius from one link point to the next
    by ``3 t^2 - 2 t^3`` (C1 along the curve: a lumen narrowest at a link point, a
    stenosis, has no corner in its wall there for the replay's Newton steps to cycle on)."""
    P = np.asarray(link_points, dtype=float).reshape(-1, 3)
    R = np.broadcast_to(np.asarray(radius, dtype=float), (len(P),))
    if len(P) < 3:
        t = np.linspace(0.0, 1.0, per_link + 1)
        return P[0] + t[:, None] * (P[-1] - P[0]), R[0] + t * (R[-1] - R[0])
    m = np.empty_like(P)
    m[1:-1] = 0.5 * (P[2:] - P[:-2])
    m[0], m[-1] = P[1] - P[0], P[-1] - P[-2]
    t = np.arange(per_link) / per_link
    h00, h10, h01, h11 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2
    pieces = (h00[None, :, None] * P[:-1, None] + h10[None, :, None] * m[:-1, None]
              + h01[None, :, None] * P[1:, None] + h11[None, :, None] * m[1:, None])
    smooth = t**2 * (3 - 2 * t)  # the radius' slope vanishes at the link points: no kink there
    radii = R[:-1, None] + smooth[None, :] * (R[1:] - R[:-1])[:, None]
    return np.vstack([pieces.reshape(-1, 3), P[-1:]]), np.concatenate([radii.ravel(), R[-1:]])


RADIUS_MM_MAX = 500.0
MARGIN_MM_MAX = 50.0
WALL_MODULUS_KPA = (0.01, 1e8)
WALL_POISSON_MAX = 0.499
DEFAULT_MARGIN_MM = 0.5


@dataclass(frozen=True)
class Lumen(Record):
    """A problem's or a solution's lumen: one radius per path link point, the margin the
    design keeps, and the wall law of the replay (:mod:`mcr_opt.replay.contact`).

    The ``[lumen]`` table of a problem (:meth:`from_section`) and the ``lumen`` object of a
    solution (:meth:`from_json`) share one check (:meth:`checked`): the same bounds and
    defaults, whichever file holds it."""

    radius_m: np.ndarray  # (N+1,) at the path's link points, origin first
    margin_m: float
    wall: str = "soft"  # a name in mcr_opt.replay.contact's registry
    wall_modulus_Pa: float = 5e3  # the phantom's (paper Sec. III-B: E ~ 5 kPa)
    wall_poisson: float = 0.45
    designed: bool = True  # the design keeps the margin (else the lumen is measured only)

    SECTION = "lumen"
    LAB_UNITS = {"radius_mm": ("radius_m", MM), "margin_mm": ("margin_m", MM),
                 "wall_modulus_kPa": ("wall_modulus_Pa", 1e3)}

    @classmethod
    def checked(cls, file, prefix: str, n_points: int, radius_mm, margin_mm, wall, wall_modulus,
                wall_poisson_ratio, designed, robot_radius_m: float | None = None,
                modulus_unit: str = "kPa") -> "Lumen":
        """The lumen of these values, each checked (InputError names ``prefix + key``);
        ``radius_mm`` a number (every point) or one per path point; ``wall_modulus`` in
        ``modulus_unit`` (kPa in a problem, Pa in a solution); with ``robot_radius_m``,
        every radius must exceed it."""
        from .errors import InputError
        from .fileio import check_array, check_number

        shape = (n_points,) if np.ndim(radius_mm) else ()
        radius = check_array(radius_mm, file, f"{prefix}radius_mm", shape, max=RADIUS_MM_MAX)
        radius = np.broadcast_to(radius, (n_points,)).astype(float)
        if np.any(radius <= 0):
            raise InputError(file, f"{prefix}radius_mm", "must be positive")
        if robot_radius_m is not None and np.any(radius * MM <= robot_radius_m):
            i = int(np.argmax(radius * MM <= robot_radius_m))
            raise InputError(file, f"{prefix}radius_mm", f"must exceed the robot's radius "
                             f"({robot_radius_m / MM:g} mm) at every path point; point {i} has {radius[i]:g} mm")
        margin = check_number(margin_mm, file, f"{prefix}margin_mm", min=0, max=MARGIN_MM_MAX)
        if not isinstance(wall, str) or wall not in WALLS:
            raise InputError(file, f"{prefix}wall", f"must be one of {', '.join(WALLS)}; got {wall!r}")
        to_Pa = {"kPa": 1e3, "Pa": 1.0}[modulus_unit]
        modulus = check_number(wall_modulus, file, f"{prefix}wall_modulus_{modulus_unit}",
                               min=WALL_MODULUS_KPA[0] * 1e3 / to_Pa, max=WALL_MODULUS_KPA[1] * 1e3 / to_Pa)
        poisson = check_number(wall_poisson_ratio, file, f"{prefix}wall_poisson_ratio", min=0,
                               max=WALL_POISSON_MAX)
        if not isinstance(designed, bool):
            raise InputError(file, f"{prefix}designed", f"must be true or false, got {designed!r}")
        return cls(radius * MM, margin * MM, wall, modulus * to_Pa, poisson, designed)

    @classmethod
    def from_section(cls, sec, n_points: int, radius_mm=None) -> "Lumen":
        """``[lumen]`` of a problem (a :class:`mcr_opt.fileio.Section`); ``radius_mm``
        when the radius comes from elsewhere (the centerline CSV's column)."""
        radius = sec.raw("radius_mm") if radius_mm is None else radius_mm
        lumen = cls.checked(sec.file, sec.prefix, n_points, radius, sec.raw("margin_mm", DEFAULT_MARGIN_MM),
                            sec.raw("wall", "soft"), sec.raw("wall_modulus_kPa", 5.0),
                            sec.raw("wall_poisson_ratio", 0.45), sec.raw("designed", True))
        sec.finish()
        return lumen

    @classmethod
    def from_json(cls, doc, n_points: int, file, key: str = "lumen") -> "Lumen | None":
        """The ``lumen`` object of a solution (docs/file-formats.md); None for null."""
        from .errors import InputError

        if doc is None:
            return None
        if not isinstance(doc, dict):
            raise InputError(file, key, "must be a table or null")
        if "radius_mm" not in doc:
            raise InputError(file, f"{key}.radius_mm", "is required")
        return cls.checked(file, f"{key}.", n_points, doc["radius_mm"], doc.get("margin_mm", DEFAULT_MARGIN_MM),
                           doc.get("wall", "soft"), doc.get("wall_modulus_Pa", 5e3),
                           doc.get("wall_poisson_ratio", 0.45), doc.get("designed", True), modulus_unit="Pa")

    def check(self, file, prefix: str = "lumen.", n_points: int | None = None,
              robot_radius_m: float | None = None) -> "Lumen":
        return self.checked(file, prefix, len(self.radius_m) if n_points is None else n_points,
                     np.asarray(self.radius_m, dtype=float) / MM, self.margin_m / MM, self.wall,
                     self.wall_modulus_Pa / 1e3, self.wall_poisson, self.designed, robot_radius_m)

    def tube(self, path_points_m) -> "Tube":
        """The lumen around this path (its link points, origin first)."""
        return Tube(*smooth_centerline(path_points_m, self.radius_m))

    def allowed_tube(self, path_points_m, robot_radius_m: float) -> "Tube":
        """The tube of the offsets the design allows the robot's centerline (:meth:`allowed_offset_m`)."""
        return Tube(*smooth_centerline(path_points_m, self.allowed_offset_m(robot_radius_m)))

    def to_json(self) -> dict:
        return {"radius_mm": [float(r) / MM for r in self.radius_m], "margin_mm": self.margin_m / MM,
                "wall": self.wall, "wall_modulus_Pa": self.wall_modulus_Pa,
                "wall_poisson_ratio": self.wall_poisson, "designed": self.designed}

    def allowed_offset_m(self, robot_radius_m: float) -> np.ndarray:
        """Per path point, how far the robot's centerline may stray from the path while
        keeping the margin: ``R - r - margin``, but never less than half the centerline
        clearance ``(R - r) / 2`` (a lumen narrower than ``r + 2 margin``, such as a 2.6 mm
        papilla for a 2 mm robot, cannot give the full margin; there the design keeps half
        of what it has)."""
        free = self.radius_m - robot_radius_m
        return np.maximum(free - self.margin_m, 0.5 * free)


class Projection(NamedTuple):
    """Nearest points on the path of n query points."""

    distance: np.ndarray  # (n,) distance from the path [m]
    radius: np.ndarray  # (n,) radius interpolated at the nearest point [m]
    normal: np.ndarray  # (n, 3) unit vector from the nearest point to p (zero on the path)
    radius_gradient: np.ndarray  # (n, 3) d radius / d p
    arc: np.ndarray  # (n,) arc length of the nearest point along the path [m]
    piece: np.ndarray  # (n,) polyline piece of the nearest point
    on_vertex: np.ndarray  # (n,) bool: the nearest point is a polyline vertex


class Tube:
    """The polyline path with radii at its points (docs/replay.md, "Lumen and contact")."""

    def __init__(self, points_m, radius_m):
        self.points = np.asarray(points_m, dtype=float).reshape(-1, 3)
        self.radius = np.broadcast_to(np.asarray(radius_m, dtype=float), (len(self.points),)).copy()
        if len(self.points) < 2:
            raise ValueError("a lumen needs a path of at least two points")
        delta = np.diff(self.points, axis=0)
        self.lengths = np.linalg.norm(delta, axis=1)
        self.unit = delta / self.lengths[:, None]
        self.arc0 = np.concatenate(([0.0], np.cumsum(self.lengths)[:-1]))
        self.slope = np.diff(self.radius) / self.lengths  # dR/ds on each piece
        self._lo = np.zeros(len(self.lengths))
        self._hi = self.lengths.copy()
        self._lo[0] = -np.inf  # the duct goes on straight before its first point ...
        self._hi[-1] = np.inf  # ... and after its last

    def in_frame(self, origin, rotation) -> "Tube":
        """The same tube in a frame with this origin and rotation (world <- frame)."""
        return Tube((self.points - np.asarray(origin)) @ np.asarray(rotation), self.radius)

    def project(self, p) -> Projection:
        """Nearest points on the path (vectorised over the n points and the pieces)."""
        p = np.asarray(p, dtype=float).reshape(-1, 3)
        rel = p[:, None, :] - self.points[None, :-1, :]  # (n, pieces, 3)
        s = np.einsum("npj,pj->np", rel, self.unit)
        s_c = np.clip(s, self._lo, self._hi)
        foot = self.points[None, :-1, :] + s_c[..., None] * self.unit[None]
        d2 = np.sum((p[:, None, :] - foot) ** 2, axis=2)
        k = np.argmin(d2, axis=1)
        idx = np.arange(len(p))
        sk, sck = s[idx, k], s_c[idx, k]
        off = p - foot[idx, k]
        dist = np.sqrt(d2[idx, k])
        normal = np.where(dist[:, None] > 0, off / np.where(dist > 0, dist, 1.0)[:, None], 0.0)
        # the radius is interpolated within the piece, and held beyond the ends
        s_r = np.clip(sck, 0.0, self.lengths[k])
        radius = self.radius[k] + self.slope[k] * s_r
        interior = (sk > 0.0) & (sk < self.lengths[k])
        radius_gradient = np.where(interior[:, None], self.slope[k][:, None] * self.unit[k], 0.0)
        on_vertex = sck != sk
        return Projection(dist, radius, normal, radius_gradient, self.arc0[k] + sck, k, on_vertex)

    def penetration(self, p, robot_radius_m: float) -> np.ndarray:
        """``d + r - R`` at each point: :meth:`project` reduced to the distance and the
        radius (the replay asks this at every evaluation, most often of a robot that
        touches nothing)."""
        rel = p[:, None, :] - self.points[None, :-1, :]
        s = np.einsum("npj,pj->np", rel, self.unit)
        s_c = np.clip(s, self._lo, self._hi)
        d2 = np.einsum("npj,npj->np", rel, rel) - s * s + (s - s_c) ** 2
        k = np.argmin(d2, axis=1)
        idx = np.arange(len(p))
        radius = self.radius[k] + self.slope[k] * np.clip(s_c[idx, k], 0.0, self.lengths[k])
        return np.sqrt(np.maximum(d2[idx, k], 0.0)) + robot_radius_m - radius

    def clearance(self, p, robot_radius_m: float) -> np.ndarray:
        """``R - d - r`` at each point [m] (negative: beyond the wall)."""
        pr = self.project(p)
        return pr.radius - pr.distance - robot_radius_m

    def distance_hessian(self, p, pr: Projection) -> np.ndarray:
        """d^2 distance / dp^2 (n, 3, 3) at points off the path: (I - u u^T - n n^T) / d on
        a piece, (I - n n^T) / d where the nearest point is a vertex. The radius is linear
        in p within a piece, so this is also the Hessian of the penetration."""
        n = len(pr.distance)
        H = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        u = self.unit[pr.piece]
        H -= np.where(pr.on_vertex[:, None, None], 0.0, u[:, :, None] * u[:, None, :])
        H -= pr.normal[:, :, None] * pr.normal[:, None, :]
        d = np.where(pr.distance > 0, pr.distance, np.inf)
        return H / d[:, None, None]


def lumen_from_json(doc, n_points: int, file, key: str = "lumen") -> Lumen | None:
    """The ``lumen`` of a solution file (docs/file-formats.md), checked; None for null."""
    return Lumen.from_json(doc, n_points, file, key)


# ----------------------------------------------------------------------------- wall laws
WALLS: dict = {}


def register_wall(cls):
    """Class decorator: a wall law by its ``name`` (``[lumen] wall`` names it)."""
    WALLS[cls.name] = cls
    return cls


def wall_for(lumen: Lumen, robot_diameter_m: float, robot_bending_EI: float) -> "WallLaw":
    return WALLS[lumen.wall](lumen, robot_diameter_m, robot_bending_EI)


class WallLaw(ABC):
    """A frictionless wall that pushes back on the robot's surface where it would cross:
    force per unit length ``k_w * penetration``, normal to the path (docs/replay.md).
    A law is a subclass that names itself and gives its foundation modulus k_w."""

    name = ""

    def __init__(self, lumen: Lumen, robot_diameter_m: float, robot_bending_EI: float):
        self.stiffness_N_per_m2 = self.foundation_modulus(lumen, robot_diameter_m, robot_bending_EI)

    @abstractmethod
    def foundation_modulus(self, lumen, robot_diameter_m, robot_bending_EI) -> float:
        """k_w [N/m^2]: wall force per unit length of the robot per metre of penetration."""


@register_wall
class SoftWall(WallLaw):
    """The phantom's gel as a Winkler foundation with Vesic's modulus for a beam on an
    elastic half-space: ``k_w = 0.65 (E_s b^4 / (E I))^(1/12) E_s / (1 - nu_s^2)``, b the
    robot's diameter, E I its bending stiffness, E_s and nu_s the gel's modulus and
    Poisson ratio (for the 2 mm robot in the 5 kPa phantom, k_w = 0.71 E_s = 3.6 kPa)."""

    name = "soft"

    def foundation_modulus(self, lumen, robot_diameter_m, robot_bending_EI) -> float:
        E_s, nu = lumen.wall_modulus_Pa, lumen.wall_poisson
        return 0.65 * (E_s * robot_diameter_m**4 / robot_bending_EI) ** (1.0 / 12.0) * E_s / (1.0 - nu**2)


RIGID_WALL_N_PER_M2 = 1e6  # 10 N/m of load (10 mN per mm, above any magnetic load here) sinks 0.01 mm


@register_wall
class RigidWall(WallLaw):
    """A rigid wall as a stiff penalty: ``k_w`` = 1e6 N/m^2, so the largest magnetic loads
    of these robots (a few mN per mm) sink the robot by micrometres."""

    name = "rigid"

    def foundation_modulus(self, lumen, robot_diameter_m, robot_bending_EI) -> float:
        return RIGID_WALL_N_PER_M2

