"""The path planner: centerline cloud -> ordered -> fitted curve -> link ends -> Q."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError
from ..model import chain_points
from .cloud import MAX_COORDINATE_MM, MAX_POINTS, MIN_POINTS, distinct_points, order_cloud, read_centerline_csv
from .curve import END_EXTENSION, END_EXTENSION_RMS, FittedCurve, PathTooShort, fit_curve, place_link_ends
from .twist import min_energy_joint_angles

MAX_START_OFFSET = 0.5  # of a link length: how far the curve may pass from the origin


@dataclass
class PlanResult:
    """A planned path. Lengths in mm (the CSV's unit) except where the name says _m."""

    joint_angles_rad: np.ndarray  # (N, 3), docs/conventions.md convention
    link_points_mm: np.ndarray  # (N+1, 3): origin, then each link end, on the curve
    cloud_mm: np.ndarray  # the input points, as read
    curve: FittedCurve
    link_length_m: float
    joint_stiffness: np.ndarray  # (3,) N m/rad
    link_ends: list = field(default_factory=list)  # per link end: fit errors (see report)
    source: str | None = None
    twist_info: dict = field(default_factory=dict)
    time_s: float = 0.0

    @property
    def n_links(self) -> int:
        return len(self.joint_angles_rad)

    @property
    def link_points_m(self) -> np.ndarray:
        return self.link_points_mm * 1e-3

    @property
    def joint_angles_deg(self) -> np.ndarray:
        return np.degrees(self.joint_angles_rad)

    @property
    def strain_energy_J(self) -> float:
        return float(0.5 * np.sum(self.joint_angles_rad**2 @ self.joint_stiffness))

    @property
    def past_fit_mm(self) -> float:
        """How far the last link end lies on the straight run-out past the fit (0: on the fit)."""
        s_end = float(self.curve.arc_at(self.curve.spline.t[-4]))
        s_last = float(self.curve.project(self.link_points_mm[-1])[1][0])
        return max(s_last - s_end, 0.0)

    @property
    def chain_error_mm(self) -> float:
        """Largest distance between the chain of Q (forward kinematics) and the link ends."""
        pts = chain_points(self.joint_angles_rad, self.link_length_m * 1e3)
        return float(np.max(np.linalg.norm(pts - self.link_points_mm, axis=1)))

    def report(self) -> dict:
        """JSON-able summary: inputs, fit quality, per-link-end errors, the angles."""
        r = self.curve.residuals
        return {
            "centerline": self.source,
            "n_points": int(len(self.cloud_mm)),
            "n_links": self.n_links,
            "link_length_mm": self.link_length_m * 1e3,
            "curve_length_mm": self.curve.length_mm,
            "residual_rms_mm": float(np.sqrt(np.mean(r**2))),
            "residual_max_mm": float(np.max(r)),
            "smoothing_lambda": self.curve.lam,
            "effective_dof": self.curve.effective_dof,
            "run_out_mm": self.curve.run_out_mm,
            "last_end_past_fit_mm": self.past_fit_mm,
            "link_ends": self.link_ends,
            "max_fit_offset_mm": max((e["fit_offset_mm"] or 0.0) for e in self.link_ends),
            "chain_error_mm": self.chain_error_mm,
            "joint_angles_deg": self.joint_angles_deg.tolist(),
            "max_twist_deg": float(np.max(np.abs(self.joint_angles_deg[:, 2]))),
            "strain_energy_J": self.strain_energy_J,
            "twist_start": self.twist_info.get("chosen_start"),
            "time_s": self.time_s,
        }


def plan_points(points_mm, n_links: int, link_length_m: float, joint_stiffness,
                source=None) -> PlanResult:
    """Plan the minimum strain energy joint angles for a centerline cloud (mm, base frame).

    ``joint_stiffness`` is (kx, ky, kz) [N m/rad], the same for every joint. Raises
    InputError (key ``rows``) when the curve is shorter than the chain or starts far
    from the insertion origin.
    """
    t0 = time.perf_counter()
    file = source if source is not None else "<centerline>"
    cloud = np.asarray(points_mm, dtype=float)
    link_mm = float(link_length_m) * 1e3
    k = np.asarray(joint_stiffness, dtype=float).reshape(3)
    _check_cloud(cloud, file, n_links, link_mm)

    order, u0 = order_cloud(cloud)
    curve = fit_curve(cloud[order], u0)
    curve.residuals = curve.residuals[np.argsort(order)]  # back to file order
    rms = float(np.sqrt(np.mean(curve.residuals**2)))
    curve.add_run_outs(max(END_EXTENSION * link_mm, END_EXTENSION_RMS * rms))
    start_u, _, start_d = curve.project(np.zeros(3))
    if start_d[0] > MAX_START_OFFSET * link_mm:
        raise InputError(file, "rows", f"the centerline passes {start_d[0]:.3g} mm from the insertion "
                         f"origin (0, 0, 0); it must start there, in the base frame")
    try:
        ends, ends_u = place_link_ends(curve, n_links, link_mm)
    except PathTooShort as exc:
        raise InputError(file, "rows", f"the path is shorter than the robot: {exc.length_mm:.3g} mm of "
                         f"curve from the origin holds {exc.placed} of {n_links} links of "
                         f"{link_mm:g} mm (N*L = {n_links * link_mm:g} mm)") from None

    q, info = min_energy_joint_angles(np.diff(ends, axis=0), k)
    result = PlanResult(q, ends, cloud, curve, float(link_length_m), k, source=source, twist_info=info)
    result.link_ends = _link_end_errors(cloud, curve, ends, ends_u, start_d[0], link_mm)
    result.time_s = time.perf_counter() - t0
    return result


def _check_cloud(cloud: np.ndarray, file, n_links: int, link_mm: float) -> None:
    """Refuse, at once, clouds no curve can be fitted to or no link placed on.

    Readers check the file; this checks the numbers (also for callers of plan_points
    with an array): the size and coordinate bounds of the CSV reader, enough distinct
    points for a cubic curve, and a cloud reaching at least half a link from the
    insertion origin (the first link end lies one link from it, and the curve may only
    run straight a little past the cloud's ends). Degenerate clouds (all points equal or
    nearly so) end here, in microseconds, instead of in the curve fit.
    """
    if cloud.ndim != 2 or cloud.shape[1] != 3:
        raise InputError(file, "rows", f"points must have shape (m, 3), got {cloud.shape}")
    if len(cloud) > MAX_POINTS:
        raise InputError(file, "rows", f"{len(cloud)} points; at most {MAX_POINTS} (resample the centerline)")
    if not np.all(np.isfinite(cloud)) or np.any(np.abs(cloud) > MAX_COORDINATE_MM):
        raise InputError(file, "rows", f"coordinates must be finite and within +-{MAX_COORDINATE_MM:g} mm")
    distinct = distinct_points(cloud)
    if distinct < MIN_POINTS:
        raise InputError(file, "rows", f"only {distinct} distinct points (1 um apart); a centerline needs "
                         f"at least {MIN_POINTS}")
    reach = float(np.max(np.linalg.norm(cloud, axis=1)))
    if reach < MAX_START_OFFSET * link_mm:
        raise InputError(file, "rows", f"every point lies within {reach:.3g} mm of the insertion origin; "
                         f"the path is shorter than the robot's first link ({link_mm:g} mm of "
                         f"N*L = {n_links * link_mm:g} mm)")


def plan_from_csv(csv_path, n_links: int, link_length_m: float, joint_stiffness) -> PlanResult:
    """Read a centerline CSV (``x_mm,y_mm,z_mm``) and plan it (see :func:`plan_points`)."""
    points = read_centerline_csv(csv_path)
    return plan_points(points, n_links, link_length_m, joint_stiffness, source=str(Path(csv_path)))


def _link_end_errors(cloud, curve, ends, ends_u, start_offset, link_mm) -> list[dict]:
    """Per link end: distances to the curve and cloud, local fit bias, chord and arc.

    ``fit_offset_mm`` is the length of the mean residual vector (cloud point minus its
    foot on the curve) over the points within a quarter link of arc around the link
    end: how far the curve, and so the link end, sits from the local middle of the
    cloud. None when fewer than 3 points are that close.
    """
    proj_u, proj_s, _ = curve.project(cloud)
    resid = cloud - curve.at(proj_u)
    nearest = cKDTree(cloud).query(ends)[0]
    ends_s = curve.arc_at(ends_u)
    window = link_mm / 4
    out = []
    for i, (p, s) in enumerate(zip(ends, ends_s)):
        near = np.abs(proj_s - s) <= window
        offset = float(np.linalg.norm(resid[near].mean(axis=0))) if near.sum() >= 3 else None
        out.append({
            "index": i,
            "point_mm": [float(x) for x in p],
            "curve_distance_mm": float(start_offset) if i == 0 else 0.0,
            "nearest_point_mm": float(nearest[i]),
            "fit_offset_mm": offset,
            "local_rms_mm": float(np.sqrt(np.mean(np.sum(resid[near] ** 2, axis=1)))) if near.sum() else None,
            "chord_mm": float(np.linalg.norm(p - ends[i - 1])) if i else 0.0,
            "arc_mm": float(s - ends_s[i - 1]) if i else 0.0,
        })
    return out
