"""Points at equal arc length along a polyline: the 1 mm stations at which the tracker,
the camera and the closed loop sample a robot's centreline (docs/file-formats.md, points-v1)."""

from __future__ import annotations

import numpy as np


def resample_arcs(points, spacing: float, length: float | None = None) -> np.ndarray:
    """Points every ``spacing`` of arc along a polyline (first point = arc 0), from arc
    ``spacing`` up to ``length`` (default: the polyline's own length), end excluded if it
    is not reached. Shape (n, 3), n = floor(length / spacing) (with a 1e-9 slack)."""
    pts = np.asarray(points, dtype=float)
    if len(pts) < 2:
        return np.zeros((0, 3))
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    total = arc[-1] if length is None else float(length)
    n = int(np.floor(total / spacing + 1e-9))
    a = np.clip(spacing * np.arange(1, n + 1), 0.0, arc[-1])
    return np.column_stack([np.interp(a, arc, pts[:, k]) for k in range(3)])
