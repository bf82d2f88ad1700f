"""A smooth curve through a noisy centerline, by arc length, and the link ends on it.

The fit is a penalised cubic B-spline (P-spline: a dense uniform knot grid, least
squares plus a second-difference penalty on the coefficients, Eilers & Marx 1996) in
a parameter that converges to arc length: fit, project every point onto the fit, take
the projections' arc lengths as the new parameters, refit (a principal-curve
iteration). The penalty weight is chosen by generalised cross-validation, so dense
noisy clouds are smoothed and sparse exact ones interpolated, with no noise level to
give. scipy's ``make_smoothing_spline`` does GCV too but takes seconds for a few
thousand points; the knot grid here is fixed at ~1 mm, so each solve is tiny.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline
from scipy.linalg import eigh
from scipy.optimize import brentq

from .cloud import project_onto_polyline

KNOT_SPACING_MM = 1.0  # finer than any duct bend of interest (radius >> 1 mm)
MAX_INTERVALS = 120  # coarser knots on paths longer than 120 mm
SAMPLE_STEP_MM = 0.02  # dense sampling for projection, arc length and root brackets
MAX_SAMPLES = 200_000  # at most this many dense samples (coarser than 0.02 mm past 4 m of path)
MAX_RUN_OUT_SAMPLES = 10_000  # per run-out
REFITS = 4  # principal-curve iterations after the first fit
PRESMOOTH = (1e4, 1e2)  # fixed relative penalty weights of the first fits (then GCV)
PENALTY_ORDER = 4  # penalise the 4th difference: bends (even changing ones) are not shrunk
GCV_GAMMA = 1.0  # plain GCV; >1 smooths dense clouds more but flattens sparse ones
END_EXTENSION = 0.02  # of a link, and
END_EXTENSION_RMS = 3.0  # of the residual RMS: straight run-out past the fit's ends,
# since a fit's ends are its noisiest part and a cloud may end right at the last link end


class PathTooShort(Exception):
    """The fitted curve ends before the last link end could be placed."""

    def __init__(self, placed: int, length_mm: float):
        self.placed = placed
        self.length_mm = length_mm
        super().__init__(f"only {placed} link ends fit on {length_mm:.3g} mm of curve")


@dataclass
class FittedCurve:
    """The fitted centerline: a spline in u plus a dense table of points and arc lengths."""

    spline: BSpline  # u -> (3,) mm, on [u_lo, u_hi]; straight tangent run-outs beyond
    u: np.ndarray  # dense parameter samples (run-outs included)
    points: np.ndarray  # spline(u), (n, 3)
    arc: np.ndarray  # arc length at each sample, mm
    lam: float  # chosen penalty weight (relative to the data term)
    effective_dof: float  # trace of the hat matrix: how many parameters the data bought
    residuals: np.ndarray  # distance of every cloud point to the curve, mm

    @property
    def length_mm(self) -> float:
        """Arc length of the fit itself (run-outs not counted)."""
        return float(self.arc_at(self.spline.t[-4]) - self.arc_at(self.spline.t[3]))

    def project(self, pts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest curve point of each point: (u, arc length, distance)."""
        return project_onto_polyline(pts, self.points, self.u)

    def arc_at(self, u) -> np.ndarray:
        return np.interp(u, self.u, self.arc)

    run_out_mm: float = 0.0

    def add_run_outs(self, run_out_mm: float) -> None:
        """Continue the dense table straight along the end tangents by ``run_out_mm``."""
        lo, hi = self.spline.t[3], self.spline.t[-4]
        keep = (self.u >= lo) & (self.u <= hi)
        grid = self.u[keep]
        run_out_mm = max(run_out_mm, 0.0)
        # The run-outs are sampled at least as coarsely as SAMPLE_STEP_MM / 2, whatever the
        # grid: on a degenerate cloud (all points nearly equal) the grid step is ~1e-9 mm
        # and the run-outs at that step took 24 GB. Past the fit, u is arc length [mm].
        step = max(grid[1] - grid[0], SAMPLE_STEP_MM / 2, run_out_mm / MAX_RUN_OUT_SAMPLES)
        n_out = int(np.ceil(run_out_mm / step))
        self.u = np.concatenate([lo - step * np.arange(n_out, 0, -1), grid, hi + step * np.arange(1, n_out + 1)])
        self.points = self.at(self.u)
        self.arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.points, axis=0), axis=1))])
        self.run_out_mm = n_out * step

    def at(self, u) -> np.ndarray:
        """Curve point(s) at u, continued straight along the end tangents past the fit."""
        u = np.asarray(u, dtype=float)
        lo, hi = self.spline.t[3], self.spline.t[-4]
        uc = np.clip(u, lo, hi)
        out = self.spline(uc)
        d1 = self.spline.derivative()
        for end in (lo, hi):
            past = (u < lo) if end == lo else (u > hi)
            if np.any(past):
                tan = d1(end)
                tan = tan / max(np.linalg.norm(tan), 1e-300)
                out = np.where(past[..., None], self.spline(end) + (u - end)[..., None] * tan, out)
        return out


def fit_curve(points: np.ndarray, u0: np.ndarray, knot_spacing=KNOT_SPACING_MM,
              refits=REFITS, run_out_mm=0.0) -> FittedCurve:
    """Fit a P-spline curve to ``points`` (mm) given first parameters ``u0`` (ordered cloud).

    ``run_out_mm``: the returned curve goes on straight this far past both ends of the
    fit, so that a cloud ending exactly at the last link end still holds it under noise.
    """
    pts = np.asarray(points, dtype=float)
    u = np.asarray(u0, dtype=float)
    for it in range(refits + 1):
        # The first parameters (projections on a zigzag backbone) are poor, and GCV would
        # follow their scatter with wiggles and end hooks that later projections lock in:
        # the early fits are stiff on purpose, only the last ones choose by GCV.
        floor = PRESMOOTH[it] if it < len(PRESMOOTH) and it < refits else None
        spline, lam, dof = _pspline_gcv(u, pts, knot_spacing, floor)
        grid = _grid(spline.t[3], spline.t[-4])
        dense = spline(grid)
        _, s_new, dist = project_onto_polyline(pts, dense)
        if it < refits:
            u = s_new  # the next fit is parameterised by (this fit's) arc length
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    curve = FittedCurve(spline, grid, dense, arc, lam, dof, dist)
    curve.add_run_outs(run_out_mm)
    return curve


def _grid(a: float, b: float) -> np.ndarray:
    """Dense samples of [a, b] every SAMPLE_STEP_MM (at most MAX_SAMPLES of them)."""
    return np.linspace(a, b, int(np.clip(np.ceil((b - a) / SAMPLE_STEP_MM) + 1, 2, MAX_SAMPLES)))


def _pspline_gcv(u: np.ndarray, y: np.ndarray, spacing: float, fixed=None):
    """Penalised least-squares cubic spline y(u), penalty weight by GCV (or ``fixed``).

    Returns (spline, relative penalty weight, effective degrees of freedom).
    """
    m = len(u)
    lo, hi = float(u.min()), float(u.max())
    if hi - lo < 1e-9:
        hi = lo + 1e-9
    # At most m coefficients (a sparse cloud may be interpolated; the penalty keeps the
    # system regular where a knot interval holds no point).
    # At most MAX_INTERVALS knot intervals keeps every solve small on long paths.
    n_int = int(np.clip(round((hi - lo) / spacing), 1, max(min(m - 3, MAX_INTERVALS), 1)))
    t = np.concatenate([[lo] * 3, np.linspace(lo, hi, n_int + 1), [hi] * 3])
    nb = n_int + 3
    B = BSpline.design_matrix(np.clip(u, lo, hi), t, 3).toarray()
    y_mean = y.mean(axis=0)  # constants are not penalised: centring only helps rounding
    yc = y - y_mean
    A = B.T @ B
    By = B.T @ yc
    D = np.diff(np.eye(nb), n=PENALTY_ORDER, axis=0)
    P = D.T @ D
    scale = np.trace(A) / max(np.trace(P), 1e-300)
    ridge = 1e-12 * np.trace(A) / nb * np.eye(nb)  # duplicate points may leave A + P singular
    if fixed is not None:
        S = A + fixed * scale * P + ridge
        return BSpline(t, np.linalg.solve(S, By) + y_mean, 3), float(fixed), float(np.trace(np.linalg.solve(S, A)))
    # Demmler-Reinsch: V^T (A + scale P) V = I, V^T (scale P) V = diag(mu), so for every
    # weight rel, (A + rel scale P)^-1 = V diag(1 / (1 - mu + rel mu)) V^T: each trial is O(nb).
    mu, V = eigh(scale * P, A + scale * P + ridge)
    mu = np.clip(mu, 0.0, 1.0)
    z = V.T @ By
    yy = float(np.sum(yc**2))
    best = None
    for rel in np.logspace(-9, 5, 57):
        d = 1.0 - mu + rel * mu
        dof = float(np.sum((1.0 - mu) / d))
        rss = max(yy - 2 * float(np.sum(z**2 / d[:, None])) + float(np.sum((1 - mu)[:, None] * z**2 / d[:, None] ** 2)), 0.0)
        gcv = rss / max(m - GCV_GAMMA * dof, 1e-9) ** 2
        if best is None or gcv < best[0]:
            best = (gcv, V @ (z / d[:, None]), rel, dof)
    _, c, rel, dof = best
    return BSpline(t, c + y_mean, 3), float(rel), dof  # B-splines sum to one


def place_link_ends(curve: FittedCurve, n_links: int, link_length_mm: float, origin=(0.0, 0.0, 0.0)):
    """Link ends on the curve, each exactly one link length (chord) from the previous.

    Link end 0 is ``origin`` (the insertion point, docs/conventions.md), which need not lie on
    the curve; it starts at the curve point nearest it. Link end i+1 is the first point
    beyond link end i where the curve leaves the sphere of radius l about it: a rigid
    link is a chord of the duct, not an arc. Returns (points (n+1, 3) mm, parameters u).
    """
    origin = np.asarray(origin, dtype=float)
    u_prev = float(curve.project(origin)[0][0])
    p_prev = origin
    pts, us = [origin], [u_prev]
    for i in range(n_links):
        g = np.linalg.norm(curve.points - p_prev, axis=1) - link_length_mm
        beyond = np.flatnonzero((curve.u > u_prev) & (g >= 0))
        if len(beyond) == 0:
            raise PathTooShort(i, float(curve.arc_at(curve.spline.t[-4]) - curve.arc_at(us[0])))
        j = int(beyond[0])
        lo = max(float(curve.u[j - 1]), u_prev) if j > 0 else u_prev

        def chord(uu, p=p_prev):
            return float(np.linalg.norm(curve.at(uu) - p)) - link_length_mm

        hi = float(curve.u[j])
        u_i = hi if chord(hi) == 0.0 else brentq(chord, lo, hi, xtol=1e-13, rtol=1e-15)
        p_prev, u_prev = curve.at(u_i), u_i
        pts.append(p_prev)
        us.append(u_i)
    return np.array(pts), np.array(us)
