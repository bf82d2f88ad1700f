"""A duct's closed surface: reading it (STL or OBJ, mm) and exact distances to it.

The reader refuses, as bad input naming the file, a mesh that is not one closed surface:
open edges (an edge with one face), edges shared by more than two faces, inconsistent
winding, or no volume. Inside-out meshes (negative volume) are turned the right way.

:class:`SurfaceDistance` answers the distance from many points to the surface at once,
with no spatial index beyond scipy's k-d tree (trimesh's own proximity queries need
rtree): a fast one (the triangles around the nearest vertices) and an exact one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import check_input_size

FORMATS = ("stl", "obj")
MAX_FACES = 2_000_000  # a segmentation's duct tree is 1e4-1e6 triangles; more is a wrong file


def read_surface(path):
    """The closed surface in ``path`` (trimesh.Trimesh, mm), or InputError naming the file."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file", "not found")
    check_input_size(path)
    kind = path.suffix.lower().lstrip(".")
    if kind not in FORMATS:
        raise InputError(path, "file", f"unknown mesh format {path.suffix!r}; give .stl or .obj")
    try:
        loaded = trimesh.load_mesh(path, file_type=kind, process=True)
    except Exception as exc:  # noqa: BLE001 - any parser failure is an unreadable file
        raise InputError(path, "file", f"cannot read as {kind.upper()}: {type(exc).__name__}: {exc}") from None
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.geometry.values() if isinstance(g, trimesh.Trimesh)]
        loaded = trimesh.util.concatenate(geoms) if geoms else None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise InputError(path, "file", "holds no triangles")
    if len(loaded.faces) > MAX_FACES:
        raise InputError(path, "faces", f"{len(loaded.faces)} triangles; at most {MAX_FACES} (decimate the mesh)")
    if not np.all(np.isfinite(loaded.vertices)):
        raise InputError(path, "vertices", "hold a non-finite coordinate")
    return check_closed(loaded, path)


def check_closed(mesh, path="<mesh>"):
    """``mesh`` if it is one closed, consistently wound surface (inside-out is fixed)."""
    counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)[1]
    open_edges = int(np.sum(counts == 1))
    if open_edges:
        raise InputError(path, "surface", f"is not closed: {open_edges} edges belong to one triangle only "
                         "(fill the holes or cap the open ends of the segmentation)")
    if np.any(counts > 2):
        raise InputError(path, "surface", f"is not a manifold: {int(np.sum(counts > 2))} edges belong to "
                         "more than two triangles")
    if not mesh.is_winding_consistent:
        raise InputError(path, "surface", "has inconsistent triangle winding (neighbouring normals disagree)")
    volume = mesh.volume
    if not np.isfinite(volume) or abs(volume) < 1e-9:
        raise InputError(path, "surface", "encloses no volume")
    if volume < 0:
        mesh.invert()  # inside-out: faces wound the other way round
    return mesh


class SurfaceDistance:
    """Unsigned distances from points to a triangle surface (mm).

    :meth:`fast` takes the triangles around the ``k`` surface vertices nearest to each
    point, on a copy of the surface subdivided to edges <= ``max_edge``: the exact distance
    whenever the nearest triangle touches one of them (on such fine, even triangles, all
    but always), else an upper bound. :meth:`exact` searches every triangle that can hold
    the nearest point."""

    def __init__(self, mesh, max_edge: float = 0.5, k: int = 8):
        import trimesh
        from scipy.spatial import cKDTree
        from trimesh.remesh import subdivide_to_size

        self.triangles = np.asarray(mesh.triangles, dtype=float)
        v, f = subdivide_to_size(mesh.vertices, mesh.faces, max_edge=max_edge, max_iter=12)
        fine = trimesh.Trimesh(v, f, process=False)
        self._fine_triangles = np.asarray(fine.triangles, dtype=float)
        self._vertex_faces = np.asarray(fine.vertex_faces)  # (n_vertices, max valence), -1 padded
        self._vertices = cKDTree(v)
        self._k = min(k, len(v))
        centroids = self.triangles.mean(axis=1)
        self._reach = float(np.max(np.linalg.norm(self.triangles - centroids[:, None], axis=2)))
        self._centroids = cKDTree(centroids)

    def fast(self, points, nearest: bool = False):
        """Distance to the nearest of the triangles around the ``k`` nearest vertices (>= exact);
        with ``nearest``, also that nearest surface point (n, 3)."""
        from trimesh.triangles import closest_point

        p = np.asarray(points, dtype=float).reshape(-1, 3)
        _, near = self._vertices.query(p, k=self._k)
        faces = self._vertex_faces[np.asarray(near).reshape(len(p), -1)].reshape(len(p), -1)
        faces = np.sort(faces, axis=1)
        faces[:, 1:][faces[:, 1:] == faces[:, :-1]] = -1  # each triangle once
        owner, col = np.nonzero(faces >= 0)
        q = closest_point(self._fine_triangles[faces[owner, col]], p[owner])
        d = np.linalg.norm(q - p[owner], axis=1)
        order = np.lexsort((d, owner))  # by point, then distance: the first of each is its nearest
        first = order[np.searchsorted(owner[order], np.arange(len(p)))]
        return (d[first], q[first]) if nearest else d[first]

    def exact(self, points, chunk: int = 64):
        """(distance (n,), nearest surface point (n, 3)): the nearest point on any triangle.

        Every triangle that can hold the nearest point has its centroid within
        ``fast(p) + reach`` of p (reach: the largest centroid-to-vertex distance)."""
        from trimesh.triangles import closest_point

        p = np.asarray(points, dtype=float).reshape(-1, 3)
        bound = self.fast(p) + self._reach
        dist = np.empty(len(p))
        nearest = np.empty((len(p), 3))
        for a in range(0, len(p), chunk):
            sl = slice(a, a + chunk)
            lists = self._centroids.query_ball_point(p[sl], bound[sl])
            counts = np.array([len(x) for x in lists])
            tri = np.concatenate([np.asarray(x, dtype=int) for x in lists])
            owner = np.repeat(np.arange(len(lists)), counts)
            q = closest_point(self.triangles[tri], p[sl][owner])
            d = np.linalg.norm(q - p[sl][owner], axis=1)
            starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
            dist[sl] = np.minimum.reduceat(d, starts)
            order = np.lexsort((d, owner))  # by query, then distance: the first of each is its nearest
            nearest[sl] = q[order[starts]]
        return dist, nearest


LONG_EDGE = 4.0  # x the median edge: a vertex with such an edge lies on a flat, CAD-like patch


def smooth_surface(mesh, iterations: int, lamb: float = 0.5, mu: float = -0.53):
    """A copy smoothed by Taubin's lambda|mu filter (a low-pass that does not shrink),
    against a segmentation's vertex noise. Vertices with an edge longer than ``LONG_EDGE``
    median edges are held: long triangles are flat patches of a designed surface (a union
    of tubes, a cap), with no noise to remove, and the umbrella operator on them would
    drag the short edges' vertices along the long ones."""
    import trimesh

    out = mesh.copy()
    if iterations <= 0:
        return out
    lengths = out.edges_unique_length
    long_edges = out.edges_unique[lengths > LONG_EDGE * np.median(lengths)]
    free = np.ones(len(out.vertices), dtype=bool)
    free[long_edges.ravel()] = False
    L = trimesh.smoothing.laplacian_calculation(out)
    v = np.array(out.vertices, dtype=float)
    f = free[:, None]
    for _ in range(int(iterations)):
        v = v + lamb * f * (L @ v - v)
        v = v + mu * f * (L @ v - v)
    out.vertices = v
    return out
