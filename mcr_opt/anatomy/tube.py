"""A closed tube swept along a 3-D polyline with a radius per point (mm).

The cross-section at each point is the circle of that radius in the curve's normal plane,
oriented by rotation-minimising frames (double reflection, Wang et al. 2008), so the tube
does not twist; both ends are closed by flat caps. The result is one watertight,
consistently wound surface (trimesh.Trimesh). Used by the phantom (the lumen as a solid)
and by the tests (surfaces with a known centerline and radius).
"""

from __future__ import annotations

import numpy as np


def arc_length(points) -> np.ndarray:
    """Cumulative arc length along a polyline, 0 at its first point."""
    return np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))))


def tangents(points) -> np.ndarray:
    """Unit tangents of a polyline (central differences, one-sided at the ends)."""
    p = np.asarray(points, dtype=float)
    t = np.gradient(p, axis=0)
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def rotation_minimizing_frames(points, first_normal=None) -> np.ndarray:
    """(n, 3) unit normals along the polyline, carried by double reflection."""
    p = np.asarray(points, dtype=float)
    t = tangents(p)
    if first_normal is None:
        helper = np.eye(3)[int(np.argmin(np.abs(t[0])))]
        first_normal = np.cross(t[0], helper)
    r = np.asarray(first_normal, dtype=float) - np.dot(first_normal, t[0]) * t[0]
    normals = np.empty_like(p)
    normals[0] = r / np.linalg.norm(r)
    for i in range(len(p) - 1):
        v1 = p[i + 1] - p[i]
        c1 = v1 @ v1
        rl = normals[i] - (2 / c1) * (v1 @ normals[i]) * v1
        tl = t[i] - (2 / c1) * (v1 @ t[i]) * v1
        v2 = t[i + 1] - tl
        c2 = v2 @ v2
        n = rl - (2 / c2) * (v2 @ rl) * v2 if c2 > 1e-30 else rl
        n -= (n @ t[i + 1]) * t[i + 1]
        normals[i + 1] = n / np.linalg.norm(n)
    return normals


def sweep_tube(points, radius, n_around: int = 48, first_normal=None):
    """The closed tube (trimesh.Trimesh) of ``radius`` (scalar or one per point) along ``points``."""
    import trimesh

    p = np.asarray(points, dtype=float).reshape(-1, 3)
    r = np.broadcast_to(np.asarray(radius, dtype=float), (len(p),))
    t = tangents(p)
    n = rotation_minimizing_frames(p, first_normal)
    b = np.cross(t, n)
    phi = 2 * np.pi * np.arange(n_around) / n_around
    ring = (np.cos(phi)[None, :, None] * n[:, None, :] + np.sin(phi)[None, :, None] * b[:, None, :])
    rings = p[:, None, :] + r[:, None, None] * ring  # (m, n_around, 3)
    m = len(p)
    vertices = np.vstack([rings.reshape(-1, 3), p[:1], p[-1:]])
    idx = np.arange(m * n_around).reshape(m, n_around)
    a, c = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    bb, d = idx[1:], np.roll(idx[1:], -1, axis=1)
    # outward normals: (n, b, t) is right-handed and phi runs from n to b
    side = np.concatenate([np.stack([a, c, d], -1).reshape(-1, 3), np.stack([a, d, bb], -1).reshape(-1, 3)])
    first, last = m * n_around, m * n_around + 1
    cap0 = np.stack([np.full(n_around, first), np.roll(idx[0], -1), idx[0]], -1)
    cap1 = np.stack([np.full(n_around, last), idx[-1], np.roll(idx[-1], -1)], -1)
    mesh = trimesh.Trimesh(vertices, np.vstack([side, cap0, cap1]), process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh
