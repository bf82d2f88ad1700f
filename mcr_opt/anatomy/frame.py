"""A centerline from the mesh frame into the robot's base frame (docs/conventions.md).

The base frame has its origin at the insertion point and the unbent robot leaves it
along +z. For a centerline that starts at the insertion point (``--start`` at the
papilla, say) the step is

    p_base = R^T (p_mesh - o),        p_mesh = o + R p_base,

with ``o`` the centerline's first point and ``R`` (mesh <- base, columns x, y, z):
z the duct's direction at the insertion point (the tangent at s = 0 of a quadratic
fitted by arc length to its first ``entry_mm`` = 3 mm, pointing into the duct), x the direction in which the rest of the
duct leaves that line most (the first principal direction of the points' offsets
across z, signed towards the farther offsets), y = z x x. A planar duct thus lies in
the base x-z plane (y = 0), as the shipped planar ducts do, bending towards +x.
When the mesh is registered to the coil frame, ``o`` and ``R`` are the problem's
``[base_frame] origin_mm`` and ``rotation``.
"""

from __future__ import annotations

import numpy as np

from .tube import arc_length

DEFAULT_ENTRY_MM = 3.0


def base_frame(points_mm, entry_mm: float = DEFAULT_ENTRY_MM) -> tuple[np.ndarray, np.ndarray]:
    """(origin o (3,), rotation R (3, 3), mesh <- base) for a centerline from its insertion point."""
    p = np.asarray(points_mm, dtype=float)
    o = p[0]
    s = arc_length(p)
    head = s <= max(entry_mm, s[min(3, len(s) - 1)])
    deg = 2 if head.sum() >= 4 else 1
    z = np.array([np.polyfit(s[head], p[head, k], deg)[-2] for k in range(3)])  # d p / d s at s = 0
    z /= np.linalg.norm(z)
    across = (p - o) - np.outer((p - o) @ z, z)
    _, sv, vt = np.linalg.svd(across, full_matrices=False)
    x = vt[0] - (vt[0] @ z) * z
    if sv[0] < 1e-9 or np.linalg.norm(x) < 1e-9:  # a straight duct: any x across z
        x = np.cross(z, np.eye(3)[int(np.argmin(np.abs(z)))])
    x /= np.linalg.norm(x)
    proj = across @ x
    if proj[np.argmax(np.abs(proj))] < 0:
        x = -x
    y = np.cross(z, x)
    return o, np.stack([x, y, z], axis=1)


def to_base(points_mm, origin, rotation) -> np.ndarray:
    """``R^T (p - o)`` for each point."""
    return (np.asarray(points_mm, dtype=float) - origin) @ np.asarray(rotation)
