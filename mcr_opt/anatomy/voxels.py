"""Which centres of a regular grid lie inside a closed surface: ray parity along z.

For every grid column (x_i, y_j) the crossings of the vertical line with the triangles
are found (barycentric test on the xy projection) and every voxel centre above an odd
number of crossings is inside. Exact for a closed surface, needs no spatial index and
fills no holes by guesswork. The grid is offset by a fraction of a voxel no mesh is
built on, so a line through a vertex or an edge (counted twice or not at all) is
practically excluded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_OFFSET = np.array([0.1234567, 0.2345678, 0.3456789])  # in voxels: no mesh's vertex lies on this lattice


@dataclass(frozen=True)
class Grid:
    origin: np.ndarray  # (3,) centre of voxel (0, 0, 0) [mm]
    pitch: float  # [mm]
    shape: tuple

    def centres(self, index) -> np.ndarray:
        return self.origin + np.asarray(index, dtype=float) * self.pitch

    def index_of(self, points) -> np.ndarray:
        return np.rint((np.asarray(points, dtype=float) - self.origin) / self.pitch).astype(int)


def grid_for(mesh, pitch: float, pad: int = 2) -> Grid:
    lo, hi = mesh.bounds
    origin = lo - (pad - _OFFSET) * pitch
    shape = tuple(int(x) for x in np.ceil((hi - origin) / pitch) + pad + 1)
    return Grid(origin, float(pitch), shape)


def inside_mask(mesh, grid: Grid) -> np.ndarray:
    """Boolean array of ``grid.shape``: the voxel centre lies inside the closed ``mesh``."""
    nx, ny, nz = grid.shape
    tri = (np.asarray(mesh.triangles, dtype=float) - grid.origin) / grid.pitch  # in voxel units
    lo = np.ceil(tri[:, :, :2].min(axis=1)).astype(int)
    hi = np.floor(tri[:, :, :2].max(axis=1)).astype(int)
    cx, cy = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0), np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    count = cx * cy
    owner = np.repeat(np.arange(len(tri)), count)
    local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    ix = lo[owner, 0] + local % np.maximum(cx[owner], 1)
    iy = lo[owner, 1] + local // np.maximum(cx[owner], 1)
    a, b, c = tri[owner, 0], tri[owner, 1], tri[owner, 2]
    # barycentric coordinates of the column (ix, iy) in the triangle's xy projection
    v0, v1 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2]
    w = np.stack([ix, iy], axis=1) - a[:, :2]
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    ok = np.abs(den) > 1e-14
    den = np.where(ok, den, 1.0)
    u = (w[:, 0] * v1[:, 1] - v1[:, 0] * w[:, 1]) / den
    v = (v0[:, 0] * w[:, 1] - w[:, 0] * v0[:, 1]) / den
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1)
    z = a[:, 2] + u * (b[:, 2] - a[:, 2]) + v * (c[:, 2] - a[:, 2])
    ix, iy, z = ix[hit], iy[hit], z[hit]
    kz = np.clip(np.ceil(z).astype(int), 0, nz)  # first voxel centre above the crossing
    toggles = np.zeros((nx, ny, nz + 1), dtype=np.int32)
    np.add.at(toggles, (ix, iy, kz), 1)
    return (np.cumsum(toggles[:, :, :nz], axis=2) % 2).astype(bool)
