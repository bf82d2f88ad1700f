"""Where the robot really enters: the base pose the closed loop estimates (docs/closed_loop.md).

The tracker reports in the *nominal* base frame (a camera calibrated to where the
insertion point should be). The robot's true base frame is that frame moved by an
offset ``o`` and turned by ``R`` (:func:`mcr_opt.rig_conditions.base_pose_matrix`): a point
``p`` of the chain in its own base frame is seen at ``y = o + R p``.

:class:`BasePose` is the estimate: the mean (``o``, ``R``) and the conventions of its
error state ``(do, dw)``, a small offset and a small rotation applied on the right,
``R <- R exp([dw]x)``, so that the filter's information matrix lives in a fixed
tangent space.
"""

from __future__ import annotations

import numpy as np

from ..model import rotation_vector_matrix, skew  # noqa: F401 - (rotation_vector_matrix also imported from here)
from ..rig_conditions import base_pose_angles


class BasePose:
    """The estimated base pose: ``offset_m`` (3) and ``rotation`` (3x3), nominal frame."""

    def __init__(self, offset_m=(0.0, 0.0, 0.0), rotation=None):
        self.offset_m = np.asarray(offset_m, dtype=float).copy()
        self.rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float).copy()

    def copy(self) -> "BasePose":
        return BasePose(self.offset_m, self.rotation)

    # ------------------------------------------------------------------ frames
    def to_nominal(self, points_base) -> np.ndarray:
        """Chain points (its own base frame, rows) as the tracker sees them."""
        return self.offset_m + np.asarray(points_base, dtype=float) @ self.rotation.T

    def to_base(self, points_nominal) -> np.ndarray:
        """Tracker points (nominal frame, rows) in the chain's own base frame."""
        return (np.asarray(points_nominal, dtype=float) - self.offset_m) @ self.rotation

    def field_in_base(self, B_nominal) -> np.ndarray:
        """A field given in the nominal base frame, in the chain's own base frame."""
        return self.rotation.T @ np.asarray(B_nominal, dtype=float)

    # ------------------------------------------------------------------ error state
    def rigid_jacobian(self, points_base) -> np.ndarray:
        """d y / d(do, dw) (3 n, 6) of the seen points at a fixed chain shape."""
        pts = np.asarray(points_base, dtype=float).reshape(-1, 3)
        J = np.zeros((3 * len(pts), 6))
        for i, p in enumerate(pts):
            J[3 * i:3 * i + 3, :3] = np.eye(3)
            J[3 * i:3 * i + 3, 3:] = -self.rotation @ skew(p)
        return J

    @staticmethod
    def field_jacobian(B_base) -> np.ndarray:
        """d(field in the chain's base frame) / dw (3, 3) at a fixed nominal field: the
        frame turns by dw, so the field it sees turns by -dw, ``[B_base]x``."""
        return skew(B_base)

    def update(self, d_offset_m, d_rotation_rad) -> None:
        self.offset_m = self.offset_m + np.asarray(d_offset_m, dtype=float)
        self.rotation = self.rotation @ rotation_vector_matrix(d_rotation_rad)
        u, _, vt = np.linalg.svd(self.rotation)  # stay a rotation through round-off
        self.rotation = u @ vt

    # ------------------------------------------------------------------ reports
    @property
    def angles_rad(self) -> np.ndarray:
        """The rotation as :func:`mcr_opt.rig_conditions.base_pose_matrix` angles."""
        return base_pose_angles(self.rotation)

    def to_log(self, covariance=None) -> dict:
        """Offset [mm] and angles [deg]; with the (6, 6) covariance of (do, dw) also the
        standard deviation of each (the tangent's, equal to the angles' to first order)."""
        out = {"base_offset_estimate_mm": (self.offset_m * 1e3).tolist(),
               "base_rotation_estimate_deg": np.degrees(self.angles_rad).tolist()}
        if covariance is not None:
            sd = np.sqrt(np.clip(np.diag(np.asarray(covariance, dtype=float)), 0.0, None))
            out["base_offset_sigma_mm"] = (sd[:3] * 1e3).tolist()
            out["base_rotation_sigma_deg"] = np.degrees(sd[3:]).tolist()
        return out

