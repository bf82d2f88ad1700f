"""The printable mold of a problem's lumen (``mcr-opt phantom``, docs/anatomy.md), in mm,
in the robot's base frame (the insertion point at the origin, the path leaving along +z).

The lumen is the one the design and the replay use (:mod:`mcr_opt.lumen`): the smooth
curve through the path's link points, the radius interpolated along it, continued
straight past both ends (here by ``EXTEND_MM``: the entry through the phantom's wall and
room to overshoot). Its centerline is sampled four times finer than the lumen's own
polyline, so the mold's channel follows it to within the chord error (< 0.02 mm here).

* A **planar** path (every link point in one plane): the paper's imprint. The lumen's
  outline in that plane (the curve offset by the radius on both sides, within the
  plane), extruded across the plane by ``depth_mm`` (centred on it: the robot moves at
  mid-depth), standing on a base plate ``base_mm`` thick that reaches ``PLATE_MARGIN_MM``
  past the channel. Silicone cast over it and lifted off has the lumen as its channel,
  open on one face (a lid closes it).
* A **3-D** path: the lumen itself as a solid core (a lost core: cast around, then
  dissolved or pulled), its circles fine enough that the facets stay within 0.005 mm of
  the radius; with ``base_mm`` > 0, a square flange that thick at the entry, across the
  entry direction, holds the core in the casting box.

The parts are joined by manifold3d's union, so the result is one closed, consistently
wound solid (checked before writing).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..lumen import SAMPLES_PER_LINK, smooth_centerline
from .tube import sweep_tube, tangents

EXTEND_MM = 5.0
PLATE_MARGIN_MM = 5.0
FLANGE_MARGIN_MM = 5.0
PLANAR_TOL_MM = 1e-6
FACET_TOL_MM = 0.005
OVERLAP_MM = 0.5  # the channel reaches this far into the plate, so that the union is one solid


def lumen_centerline(problem):
    """(points (n, 3) [mm], radius (n,) [mm]) of the problem's lumen, base frame, extended at both ends."""
    from .. import model

    if problem.lumen is None:
        raise InputError(problem.file, "lumen", "the problem has no [lumen] table; the phantom is its mold")
    link_points = model.chain_points(problem.path_joint_angles_rad, problem.robot.link_length_m) * 1e3
    pts, rad = smooth_centerline(link_points, problem.lumen.radius_m * 1e3, per_link=4 * SAMPLES_PER_LINK)
    step = float(np.median(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    n_ext = max(2, int(math.ceil(EXTEND_MM / step)))
    e = np.linspace(0.0, EXTEND_MM, n_ext + 1)[1:]
    t0, t1 = _unit(pts[1] - pts[0]), _unit(pts[-1] - pts[-2])
    pts = np.vstack([pts[0] - e[::-1, None] * t0, pts, pts[-1] + e[:, None] * t1])
    rad = np.concatenate([np.full(n_ext, rad[0]), rad, np.full(n_ext, rad[-1])])
    return pts, rad


def _unit(v):
    return v / np.linalg.norm(v)


def path_plane(points):
    """The unit normal of the plane holding every point, or None for a 3-D path."""
    c = points - points.mean(axis=0)
    _, sv, vt = np.linalg.svd(c, full_matrices=False)
    normal = vt[2] * np.sign(vt[2][np.argmax(np.abs(vt[2]))])  # its largest component positive: +y for x-z
    return normal if np.max(np.abs(c @ normal)) < PLANAR_TOL_MM else None


def build_phantom(problem, depth_mm: float | None = None, base_mm: float | None = None):
    """The mold (trimesh.Trimesh, mm, base frame) and a description dict."""
    import trimesh

    pts, rad = lumen_centerline(problem)
    normal = path_plane(pts)
    _check_bend(pts, rad, problem.file)
    if normal is not None:
        depth = 2.0 * float(rad.max()) if depth_mm is None else float(depth_mm)
        base = 3.0 if base_mm is None else float(base_mm)
        parts = [_ridge(pts, rad, normal, depth, base)]
        if base > 0:
            parts.append(_plate(pts, rad, normal, depth, base))
        kind = "planar"
    else:
        if depth_mm is not None:
            raise InputError("--depth-mm", None, "sets the channel depth of a planar lumen; this path is 3-D "
                             "(the mold is the lumen's core)")
        base = 0.0 if base_mm is None else float(base_mm)
        depth = None
        parts = [sweep_tube(pts, rad, _n_around(rad.max()))]
        if base > 0:
            parts.append(_flange(pts, rad, base))
        kind = "3-D core"
    solid = parts[0] if len(parts) == 1 else trimesh.boolean.union(parts, engine="manifold")
    if not (solid.is_watertight and solid.is_winding_consistent and solid.volume > 0):
        raise RuntimeError("the mold's union is not one closed solid")
    info = {"kind": kind, "depth_mm": depth, "base_mm": base, "extend_mm": EXTEND_MM,
            "plane_normal": None if normal is None else [float(v) for v in normal],
            "volume_mm3": float(solid.volume), "faces": int(len(solid.faces)),
            "bounds_mm": solid.bounds.tolist()}
    return solid, info


def _n_around(r_max):
    """Facets around: the polygon's flats within FACET_TOL_MM of the circle."""
    return int(min(512, max(24, math.ceil(math.pi / math.acos(1.0 - FACET_TOL_MM / r_max)))))


def _check_bend(pts, rad, file):
    """The wall offset by the radius folds where the bend radius is smaller than the lumen's."""
    t = tangents(pts)
    ds = np.linalg.norm(np.gradient(pts, axis=0), axis=1)
    kappa = np.linalg.norm(np.gradient(t, axis=0), axis=1) / ds
    worst = int(np.argmax(kappa * rad))
    if kappa[worst] * rad[worst] >= 0.95:
        raise InputError(file, "lumen.radius_mm", f"{rad[worst]:.3g} mm exceeds the path's bend radius "
                         f"{1 / kappa[worst]:.3g} mm there: the duct's wall would fold")


def _ridge(pts, rad, normal, depth, base):
    """The channel's outline in the path plane, extruded across it from -depth/2 to +depth/2
    (and OVERLAP_MM further down into the plate when there is one)."""
    import trimesh

    t = tangents(pts)
    across = np.cross(normal, t)
    across /= np.linalg.norm(across, axis=1, keepdims=True)
    left, right = pts + rad[:, None] * across, pts - rad[:, None] * across
    lo = -0.5 * depth - (OVERLAP_MM if base > 0 else 0.0)
    hi = 0.5 * depth
    n = len(pts)
    # vertex blocks: left-low, left-high, right-low, right-high
    V = np.vstack([left + lo * normal, left + hi * normal, right + lo * normal, right + hi * normal])
    LL, LH, RL, RH = (np.arange(n) + k * n for k in range(4))
    faces = []

    def strip(a, b):  # quads (a_i, a_i+1, b_i+1, b_i)
        faces.append(np.stack([a[:-1], a[1:], b[1:]], 1))
        faces.append(np.stack([a[:-1], b[1:], b[:-1]], 1))

    strip(LH, RH)  # top
    strip(RL, LL)  # bottom
    strip(LL, LH)  # left wall
    strip(RH, RL)  # right wall
    for i in (0, n - 1):  # the two end faces
        faces.append(np.array([[LL[i], RL[i], RH[i]], [LL[i], RH[i], LH[i]]]))
    mesh = trimesh.Trimesh(V, np.vstack(faces), process=True)
    trimesh.repair.fix_normals(mesh)
    return mesh


def _plate(pts, rad, normal, depth, base):
    """A box under the channel: PLATE_MARGIN_MM past its outline in the plane, ``base`` thick."""
    import trimesh

    e1 = _unit(pts[-1] - pts[0] - ((pts[-1] - pts[0]) @ normal) * normal)
    e2 = np.cross(normal, e1)
    R = np.stack([e1, e2, normal], axis=1)
    local = (pts - pts.mean(axis=0)) @ R
    r = float(rad.max()) + PLATE_MARGIN_MM
    lo, hi = local[:, :2].min(axis=0) - r, local[:, :2].max(axis=0) + r
    centre_local = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, -0.5 * depth - 0.5 * base])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = pts.mean(axis=0) + R @ centre_local
    return trimesh.creation.box(extents=(hi[0] - lo[0], hi[1] - lo[1], base), transform=T)


def _flange(pts, rad, base):
    """A square plate across the entry direction at the core's proximal end."""
    import trimesh

    z = _unit(pts[1] - pts[0])
    x = _unit(np.cross(z, np.eye(3)[int(np.argmin(np.abs(z)))]))
    y = np.cross(z, x)
    side = 2.0 * (float(rad.max()) + FLANGE_MARGIN_MM)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = pts[0] + 0.5 * base * z  # from the core's proximal end, ``base`` into the duct
    return trimesh.creation.box(extents=(side, side, base), transform=T)
