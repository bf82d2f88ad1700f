"""A duct's centerline and radius from its closed surface (docs/anatomy.md).

0. **Smoothing.** Taubin smoothing of the surface (20 iterations by default), against a
   segmentation's vertex noise.
1. **Inside.** The voxel centres inside the surface on a grid of pitch ~R/8 (R = 2 V / A,
   the radius of a tube of the surface's volume and area), by ray parity
   (:mod:`.voxels`), and their Euclidean distance to the outside
   (``scipy.ndimage.distance_transform_edt``).
2. **Route.** The cheapest 26-connected route through the inside from the inside voxel
   nearest ``start`` to the one nearest ``end``, each step costing its length over the
   squared distance to the wall (``skimage.graph.MCP_Geometric``): it keeps to the middle,
   takes the two points' branch of a duct tree, and proves that a route exists.
3. **Refinement.** The route, smoothed and resampled every ``step_mm``; each point moved
   in its normal plane to the local maximum of the distance to the surface (the centre
   of the largest inscribed sphere there; pattern search that never leaves the sphere it
   has, so never the inside); a smoothing spline through the moved points by arc length
   (its weight by generalised cross-validation); twice.
4. **Radius.** The exact distance from each final point to the surface.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from .mesh import SurfaceDistance, smooth_surface
from .tube import arc_length, tangents
from .voxels import grid_for, inside_mask

MAX_VOXELS = 16_000_000  # the route search holds ~40 bytes a voxel: <= ~0.7 GB; a duct needs far fewer at R/8
DEFAULT_STEP_MM = 0.25
MAX_STEP_MM = 0.5  # the rows' arc step is at most this (docs/file-formats.md)
DEFAULT_SMOOTHING = 20  # Taubin iterations: a segmentation's vertex noise would bias the inscribed spheres low
REFINE_PASSES = 2


@dataclass
class Centerline:
    """Points (n, 3) [mm] in the mesh frame, every ``step_mm`` of arc, and the radius there."""

    points_mm: np.ndarray
    radius_mm: np.ndarray
    report: dict = field(default_factory=dict)

    @property
    def arc_mm(self) -> np.ndarray:
        return arc_length(self.points_mm)

    def narrowest(self, skip_mm: float = 0.0) -> tuple[float, float]:
        """(arc, radius) of the narrowest point, ``skip_mm`` from each end left out (the caps)."""
        s = self.arc_mm
        keep = (s >= skip_mm) & (s <= s[-1] - skip_mm)
        i = np.flatnonzero(keep)[np.argmin(self.radius_mm[keep])]
        return float(s[i]), float(self.radius_mm[i])


def extract_centerline(mesh, start, end, *, step_mm: float = DEFAULT_STEP_MM, pitch_mm: float | None = None,
                       smoothing: int = DEFAULT_SMOOTHING, source="<mesh>") -> Centerline:
    """The centerline of the closed ``mesh`` between the points nearest ``start`` and ``end`` (mm).

    ``smoothing`` Taubin iterations (:func:`.mesh.smooth_surface`) are applied to a copy
    of the surface first: vertex noise of 0.05 mm, a segmentation's, would otherwise
    make every inscribed sphere ~0.1 mm too small (it touches the most inward vertices)."""
    from scipy import ndimage

    t0 = time.perf_counter()
    if smoothing:
        mesh = smooth_surface(mesh, smoothing)
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    r_scale = 2.0 * mesh.volume / mesh.area
    pitch = float(pitch_mm) if pitch_mm else min(max(r_scale / 8.0, 0.02), 0.5)
    extent = np.ptp(mesh.bounds, axis=0)
    while np.prod(np.ceil(extent / pitch) + 6) > MAX_VOXELS:
        pitch *= 1.25
    grid = grid_for(mesh, pitch)
    inside = inside_mask(mesh, grid)
    if not inside.any():
        raise InputError(source, "surface", f"no voxel centre of a {pitch:.3g} mm grid lies inside (too thin)")
    depth = ndimage.distance_transform_edt(inside) * pitch
    labels, _ = ndimage.label(inside, structure=np.ones((3, 3, 3)))

    idx = np.argwhere(inside)
    centres = grid.centres(idx)
    ends = []
    for name, p in (("--start", start), ("--end", end)):
        k = int(np.argmin(np.sum((centres - p) ** 2, axis=1)))
        ends.append((name, idx[k], float(np.linalg.norm(centres[k] - p))))
    (_, i0, off0), (_, i1, off1) = ends
    if labels[tuple(i0)] != labels[tuple(i1)]:
        raise InputError(source, "--start/--end", "no route inside the surface joins the points nearest "
                         f"{_fmt(start)} and {_fmt(end)} (they lie in separate parts of the mesh)")
    route = _route(inside, depth, i0, i1, pitch)
    if len(route) < 2:
        raise InputError(source, "--start/--end", "the points nearest start and end are the same voxel")

    surface = SurfaceDistance(mesh, max_edge=min(max(r_scale / 4.0, 0.05), 1.0))
    curve = grid.centres(route)
    curve = _resample(_moving_average(_resample(curve, pitch), max(1, int(round(r_scale / pitch)))), step_mm)
    for _ in range(REFINE_PASSES):
        moved = _recentre(curve, surface)
        curve = _resample(_smooth(moved), step_mm)
    radius, nearest = surface.exact(curve)
    curve, radius, capped = _capped_ends(curve, radius, nearest, r_scale)
    arc = arc_length(curve)
    curve = _resample(curve, step_mm)  # the continued ends changed the arc a little
    radius = np.interp(arc_length(curve), arc, radius)
    line = Centerline(curve, radius)
    arc, r_min = line.narrowest(skip_mm=min(2 * r_scale, 0.25 * line.arc_mm[-1]))
    line.report = {"source": str(source), "points": len(curve), "length_mm": float(line.arc_mm[-1]),
                   "step_mm": float(np.max(np.diff(line.arc_mm))), "pitch_mm": pitch,
                   "start_offset_mm": off0, "end_offset_mm": off1,
                   "radius_min_mm": r_min, "radius_min_arc_mm": arc,
                   "radius_max_mm": float(radius.max()), "capped_end_mm": capped,
                   "time_s": time.perf_counter() - t0}
    return line


def _fmt(p) -> str:
    return "(" + ", ".join(f"{x:g}" for x in p) + ")"


def _route(inside, depth, i0, i1, pitch) -> np.ndarray:
    """Voxel indices of the cheapest route, cost per unit length 1 / depth^2 (inf outside)."""
    from skimage.graph import MCP_Geometric

    # crop to the bounding box of the inside: the route never leaves it
    lo = np.argwhere(inside).min(axis=0)
    hi = np.argwhere(inside).max(axis=0) + 1
    box = tuple(slice(a, b) for a, b in zip(lo, hi))
    d = depth[box]
    cost = np.where(d > 0, 1.0 / np.maximum(d, 0.5 * pitch) ** 2, np.inf)
    mcp = MCP_Geometric(cost, fully_connected=True)
    mcp.find_costs([tuple(i0 - lo)], [tuple(i1 - lo)])
    return np.asarray(mcp.traceback(tuple(i1 - lo))) + lo


def _resample(p, step) -> np.ndarray:
    """The polyline at equal arc steps no longer than ``step`` (ends kept)."""
    s = arc_length(p)
    n = max(2, int(math.ceil(s[-1] / step)) + 1)
    q = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(q, s, p[:, k]) for k in range(3)], axis=1)


def _moving_average(p, half: int) -> np.ndarray:
    """Centred moving average (window 2 half + 1, shrinking at the ends; ends kept)."""
    c = np.vstack([np.zeros((1, 3)), np.cumsum(p, axis=0)])
    i = np.arange(len(p))
    lo, hi = np.maximum(i - half, 0), np.minimum(i + half, len(p) - 1)
    w = np.minimum(i - lo, hi - i)  # symmetric window: no pull at the ends
    return (c[i + w + 1] - c[i - w]) / (2 * w + 1)[:, None]


def _smooth(p) -> np.ndarray:
    """A smoothing spline through the points by arc length, weight by GCV, per coordinate."""
    from scipy.interpolate import make_smoothing_spline

    s = arc_length(p)
    keep = np.concatenate(([True], np.diff(s) > 1e-9))
    s, p = s[keep], p[keep]
    if len(s) < 6:
        return p
    return np.stack([make_smoothing_spline(s, p[:, k])(s) for k in range(3)], axis=1)


def _capped_ends(curve, radius, nearest, r_scale):
    """Near a capped end (a segmentation's cut, not a narrowing of the duct) the largest
    sphere touches the cap: where the nearest wall lies more ahead or behind than across,
    in the first and last runs of points, the duct is continued from the points whose
    spheres touch the side wall only (a quadratic by arc through the next two radii of
    them), with the radius of the first of them. Returns the curve, the radius and the arc so replaced at
    each end [mm]."""
    t = tangents(curve)
    capped = np.abs(np.sum((curve - nearest) * t, axis=1)) > 0.5 * radius
    n = len(curve)
    lead = int(np.argmin(capped)) if not capped.all() else n
    trail = int(np.argmin(capped[::-1])) if not capped.all() else n
    s = arc_length(curve)
    if lead + trail >= n - 2:
        return curve, radius, [0.0, 0.0]
    curve, radius = curve.copy(), radius.copy()
    for i0, idx, sign in ((lead, np.arange(lead), 1), (n - 1 - trail, np.arange(n - trail, n), -1)):
        if not len(idx):
            continue
        # a quadratic by arc through the side-wall points of the next two radii: carries the bend on
        window = np.flatnonzero((sign * (s - s[i0]) >= 0) & (np.abs(s - s[i0]) <= 2 * r_scale)
                                & (np.arange(n) >= lead) & (np.arange(n) <= n - 1 - trail))
        if len(window) < 4:
            continue
        for c in range(3):
            coef = np.polyfit(s[window] - s[i0], curve[window, c], 2)
            curve[idx, c] = np.polyval(coef, s[idx] - s[i0])
        radius[idx] = radius[i0]
    return curve, radius, [float(s[lead]), float(s[-1] - s[n - 1 - trail])]


def _recentre(curve, surface: SurfaceDistance, tol_mm: float = 0.002, iterations: int = 60) -> np.ndarray:
    """Each point moved in its normal plane to the local maximum of the distance to the surface.

    Ascent along the in-plane part of the distance's gradient (away from the nearest
    surface point), a step kept only when it increases the distance (then the next is
    longer, else halved); a step never exceeds 0.9 times the distance, so it stays in
    the inscribed sphere it has (inside). A point whose nearest wall lies ahead or behind
    (an end cap: the gradient more along the tangent than across it) stays where it is:
    the plane's maximum there would run up the cap's edge, not to the middle."""
    t = tangents(curve)
    x = curve.copy()
    f, q = surface.fast(x, nearest=True)
    capped = np.abs(np.sum((x - q) * t, axis=1)) > 0.5 * f
    step = np.where(capped, 0.0, 0.3 * f)
    for _ in range(iterations):
        g = x - q
        g -= np.sum(g * t, axis=1, keepdims=True) * t
        norm = np.linalg.norm(g, axis=1)
        active = (step > tol_mm) & (norm > 1e-12)
        if not active.any():
            break
        a = np.flatnonzero(active)
        cand = x[a] + (step[a] / norm[a])[:, None] * g[a]
        fc, qc = surface.fast(cand, nearest=True)
        gain = fc > f[a] + 1e-9
        up, down = a[gain], a[~gain]
        x[up], f[up], q[up] = cand[gain], fc[gain], qc[gain]
        step[up] *= 1.2
        step[down] *= 0.5
        step = np.minimum(step, 0.9 * f)
    return x
