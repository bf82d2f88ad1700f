"""Duct surfaces with a known centerline and radius, for tests and benchmarks (mm).

* :func:`helix_duct`: a tube swept along a 3-D helix (bend radius 7.5 mm) with a
  radius that varies along it and a stenosis (a Gaussian narrowing) at a known arc;
* :func:`bifurcation`: a trunk and two daughter tubes, joined as one closed surface
  (manifold3d's union);
* :func:`with_vertex_noise`: every vertex moved by Gaussian noise (a segmentation's
  surface roughness).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .tube import arc_length, sweep_tube  # noqa: F401 - also for callers building test tubes


@dataclass(frozen=True)
class KnownDuct:
    mesh: object  # trimesh.Trimesh
    curves: tuple  # true centerlines, each (m, 3) densely sampled [mm]
    radii: tuple  # the true radius at each of their points [mm]


def distance_to_curve(points, curve, radius=None):
    """Distance of each point to the polyline ``curve`` (exact, segment by segment), and the
    radius there (``radius`` per curve point, interpolated), for scoring a centerline."""
    p = np.asarray(points, float)[:, None, :]
    a, b = curve[:-1][None], curve[1:][None]
    ab = b - a
    u = np.clip(np.sum((p - a) * ab, axis=2) / np.sum(ab * ab, axis=2), 0.0, 1.0)
    d = np.linalg.norm(p - (a + u[..., None] * ab), axis=2)
    k = np.argmin(d, axis=1)
    i = np.arange(len(d))
    r = None if radius is None else radius[k] + u[i, k] * (radius[k + 1] - radius[k])
    return d[i, k], r


def helix_points(n: int = 2000, turn: float = 1.5 * np.pi, coil_mm: float = 6.0, rise_mm: float = 3.0):
    """A helix of radius ``coil_mm`` rising ``rise_mm`` per radian: bend radius (c^2 + r^2) / c."""
    th = np.linspace(0.0, turn, n)
    return np.stack([coil_mm * np.cos(th) - coil_mm, coil_mm * np.sin(th), rise_mm * th], axis=1)


def stenosed_radius(s, base_mm: float = 2.0, wave_mm: float = 0.3, stenosis_at_mm: float = 18.0,
                    depth: float = 0.45, width_mm: float = 3.0):
    """A radius that varies along the arc s (one slow wave) with a Gaussian stenosis of
    relative ``depth`` centred at ``stenosis_at_mm``."""
    s = np.asarray(s, dtype=float)
    wave = base_mm + wave_mm * np.sin(2 * np.pi * s / max(s[-1], 1e-9))
    return wave * (1.0 - depth * np.exp(-(((s - stenosis_at_mm) / width_mm) ** 2)))


def helix_duct(ring_spacing_mm: float = 0.25, n_around: int = 40, **radius_kw) -> KnownDuct:
    """The stenosed helix duct: a closed tube with flat caps."""
    fine = helix_points()
    radius = stenosed_radius(arc_length(fine), **radius_kw)
    s = arc_length(fine)
    stations = np.linspace(0.0, s[-1], int(np.ceil(s[-1] / ring_spacing_mm)) + 1)
    rings = np.stack([np.interp(stations, s, fine[:, k]) for k in range(3)], axis=1)
    mesh = sweep_tube(rings, np.interp(stations, s, radius), n_around)
    return KnownDuct(mesh, (fine,), (radius,))


def _bent(start, direction, length_mm, bend_deg, bend_axis, n=800):
    """An arc of ``bend_deg`` about ``bend_axis`` leaving ``start`` along ``direction``, arc length ``length_mm``."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    k = np.asarray(bend_axis, float) / np.linalg.norm(bend_axis)
    s = np.linspace(0.0, length_mm, n)
    pts = np.empty((n, 3))
    angle_total = np.radians(bend_deg)
    straight = 0.0
    p, t = np.asarray(start, float).copy(), d.copy()
    pts[0] = p
    ds = s[1] - s[0]
    for i in range(1, n):
        if s[i] > straight:
            a = angle_total * ds / (length_mm - straight)
            t = t * np.cos(a) + np.cross(k, t) * np.sin(a) + k * (k @ t) * (1 - np.cos(a))
        p = p + ds * t
        pts[i] = p
    return pts


def bifurcation(n_around: int = 32, ring_spacing_mm: float = 0.3) -> KnownDuct:
    """A straight 20 mm trunk (radius 2.5) along +z, and two daughters from its end: radius
    2.0 leaving 25 deg towards +x and bending 20 deg more, radius 1.6 leaving 35 deg
    towards -x (and a little +y) and bending 20 deg more; one closed surface. Curves:
    trunk + daughter 1, trunk + daughter 2 (each from z = 0)."""
    import trimesh

    trunk = np.stack([np.zeros(201), np.zeros(201), np.linspace(0.0, 20.0, 201)], axis=1)
    a1, a2 = np.radians(25.0), np.radians(35.0)
    d1 = _bent(trunk[-1], [np.sin(a1), 0, np.cos(a1)], 20.0, 20.0, [0, 1, 0])
    d2 = _bent(trunk[-1], [-np.sin(a2), 0.3 * np.sin(a2), np.cos(a2)], 18.0, 20.0, [-0.3, -1, 0])
    radius = (2.5, 2.0, 1.6)

    def tube(points, r, back_mm):
        t = (points[1] - points[0]) / np.linalg.norm(points[1] - points[0])
        lead = points[0] - t * back_mm  # start inside the trunk, so the union has no seam at a cap
        pts = np.vstack([lead, points])
        s = arc_length(pts)
        stations = np.linspace(0.0, s[-1], int(np.ceil(s[-1] / ring_spacing_mm)) + 1)
        return sweep_tube(np.stack([np.interp(stations, s, pts[:, k]) for k in range(3)], axis=1), r, n_around)

    parts = [tube(trunk, radius[0], 0.0), tube(d1, radius[1], 2.0), tube(d2, radius[2], 2.0)]
    mesh = trimesh.boolean.union(parts, engine="manifold")
    curves = (np.vstack([trunk, d1[1:]]), np.vstack([trunk, d2[1:]]))
    radii = tuple(np.concatenate([np.full(len(trunk), radius[0]), np.full(len(c) - len(trunk), r)])
                  for c, r in zip(curves, radius[1:]))
    return KnownDuct(mesh, curves, radii)


def with_vertex_noise(mesh, sigma_mm: float = 0.05, seed: int = 0):
    """A copy with every vertex moved by isotropic Gaussian noise of ``sigma_mm`` per axis."""
    noisy = mesh.copy()
    rng = np.random.default_rng(seed)
    noisy.vertices = noisy.vertices + rng.normal(0.0, sigma_mm, noisy.vertices.shape)
    return noisy
