"""Centerline point clouds: reading the CSV and putting the points in order along the duct."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra, minimum_spanning_tree
from scipy.spatial import cKDTree

from ..errors import InputError
from ..fileio import data_lines, read_text

COLUMNS = ("x_mm", "y_mm", "z_mm")
MIN_POINTS = 4  # a cubic curve needs four points; fewer cannot say where a bend is
MAX_POINTS = 50_000  # a CT centerline at 0.01 mm over 500 mm; memory stays < ~300 MB
MAX_COORDINATE_MM = 10_000.0  # +-10 m from the insertion point: beyond any rig
SMALL_COMPONENT = 256  # see _spanning_tree
DISTINCT_MM = 1e-3  # points closer than 1 um are one point (CT and EM resolution is ~0.1 mm)


def read_centerline_csv(path) -> np.ndarray:
    """Read a centerline CSV (header with ``x_mm,y_mm,z_mm``, any column order).

    Blank lines and lines starting with ``#`` are skipped; other columns are ignored.
    Returns the points in mm, shape (m, 3), in file order. Every problem raises
    :class:`InputError` naming the file and the line (and column) at fault.
    """
    return read_centerline_columns(path)


def read_centerline_columns(path, extra: tuple = ()) -> np.ndarray:
    """:func:`read_centerline_csv` with more columns after the coordinates (m, 3 + len(extra));
    an extra column must hold positive numbers (a radius)."""
    path = Path(path)
    text = read_text(path)

    rows = data_lines(text)
    if not rows:
        raise InputError(path, "line 1", f"empty file: need a header with columns {','.join(COLUMNS)}")
    header_line, header_text = rows[0]
    header = [h.strip() for h in next(csv.reader([header_text]))]
    columns = COLUMNS + tuple(extra)
    missing = [c for c in columns if c not in header]
    if missing:
        raise InputError(path, f"line {header_line}",
                         f"header lacks column {', '.join(missing)} (need {','.join(columns)}, got {','.join(header)})")
    index = [header.index(c) for c in columns]

    if len(rows) - 1 > MAX_POINTS:
        raise InputError(path, "rows", f"{len(rows) - 1} data rows; at most {MAX_POINTS} (resample the centerline)")
    points = np.empty((len(rows) - 1, len(columns)))
    for r, (line_no, line) in enumerate(rows[1:]):
        fields = next(csv.reader([line]))
        if len(fields) != len(header):
            raise InputError(path, f"line {line_no}", f"expected {len(header)} fields, got {len(fields)}")
        for a, (col, j) in enumerate(zip(columns, index)):
            cell = fields[j].strip()
            try:
                value = float(cell)
            except ValueError:
                raise InputError(path, f"line {line_no}, column {col}",
                                 f"not a number: {cell!r}" if cell else "empty") from None
            if not math.isfinite(value):
                raise InputError(path, f"line {line_no}, column {col}", f"not a finite number: {cell!r}")
            if a >= 3 and value <= 0:
                raise InputError(path, f"line {line_no}, column {col}", f"must be positive, got {cell!r}")
            if abs(value) > MAX_COORDINATE_MM:
                raise InputError(path, f"line {line_no}, column {col}",
                                 f"{value:g} mm is beyond +-{MAX_COORDINATE_MM:g} mm (10 m) of the insertion point")
            points[r, a] = value
    if len(points) < MIN_POINTS:
        raise InputError(path, "rows", f"{len(points)} data rows; a centerline needs at least {MIN_POINTS}")
    return points


def distinct_points(points: np.ndarray) -> int:
    """How many points differ by at least DISTINCT_MM (on a 1 um grid)."""
    return len(np.unique(np.round(np.asarray(points, dtype=float) / DISTINCT_MM), axis=0))


def order_cloud(points: np.ndarray, origin=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Order an unordered (noisy) cloud along the curve it samples.

    The backbone is the longest path (diameter) of the cloud's Euclidean minimum
    spanning tree: noise only adds short side branches, so the diameter runs end to end
    along the duct whatever the sampling density. It is oriented to start at the end
    nearer ``origin``. Every point is then projected onto the backbone polyline; the
    projection's arc length is a first, roughly arc-length, curve parameter that the
    curve fit refines (see :func:`mcr_opt.planning.curve.fit_curve`).

    Returns ``(order, u)``: indices sorting the points, and their parameters (sorted).
    """
    pts = np.asarray(points, dtype=float)
    m = len(pts)
    tree = _spanning_tree(pts)
    dist0 = dijkstra(tree, directed=False, indices=0)
    a = int(np.argmax(dist0))
    dist_a, pred = dijkstra(tree, directed=False, indices=a, return_predecessors=True)
    b = int(np.argmax(dist_a))
    path = [b]
    while path[-1] != a:
        path.append(int(pred[path[-1]]))
    path = path[::-1]  # a ... b
    origin = np.asarray(origin, dtype=float)
    if np.linalg.norm(pts[b] - origin) < np.linalg.norm(pts[a] - origin):
        path = path[::-1]
    backbone = pts[path]
    u = project_onto_polyline(pts, backbone)[1] if len(backbone) > 1 else np.zeros(m)
    order = np.argsort(u, kind="stable")
    return order, u[order]


def _spanning_tree(pts: np.ndarray):
    """Euclidean minimum spanning tree from a k-nearest-neighbour graph (made connected)."""
    m = len(pts)
    k = min(m - 1, 12)
    kd = cKDTree(pts)
    dist, idx = kd.query(pts, k=k + 1)
    rows = np.repeat(np.arange(m), k)
    cols = idx[:, 1:].ravel()
    # +1e-12: csgraph treats a zero weight as "no edge", and duplicate points are allowed
    weights = dist[:, 1:].ravel() + 1e-12
    rows, cols, weights = list(rows), list(cols), list(weights)
    graph = coo_matrix((weights, (rows, cols)), shape=(m, m)).tocsr()
    n_comp, labels = connected_components(graph, directed=False)
    while n_comp > 1:  # sparse, uneven sampling: join each component to its nearest other
        # (Boruvka: the number of components at least halves per pass.) A component of s
        # points finds its nearest outside point among the s + 1 nearest neighbours of
        # its points in the whole cloud's tree (at most s - 1 others are inside), so
        # small components, however many, cost no tree of their own; only components
        # over SMALL_COMPONENT points (at most m / SMALL_COMPONENT of them) build one.
        for c in range(n_comp):
            inside = np.flatnonzero(labels == c)
            if len(inside) <= SMALL_COMPONENT:
                d, j = kd.query(pts[inside], k=min(len(inside) + 1, m))
                d, j = d.reshape(len(inside), -1), j.reshape(len(inside), -1)
                d = np.where(labels[j] != c, d, np.inf)
                flat = int(np.argmin(d))
                a, b = divmod(flat, d.shape[1])
                i_in, i_out, dist_ab = int(inside[a]), int(j[a, b]), float(d[a, b])
            else:
                outside = np.flatnonzero(labels != c)
                d, j = cKDTree(pts[outside]).query(pts[inside])
                best = int(np.argmin(d))
                i_in, i_out, dist_ab = int(inside[best]), int(outside[j[best]]), float(d[best])
            rows.append(i_in)
            cols.append(i_out)
            weights.append(dist_ab + 1e-12)
        graph = coo_matrix((weights, (rows, cols)), shape=(m, m)).tocsr()
        n_comp, labels = connected_components(graph, directed=False)
    return minimum_spanning_tree(graph)


def project_onto_polyline(pts: np.ndarray, line: np.ndarray, params=None):
    """Nearest point on a polyline for each point: (parameter, arc length, distance).

    ``params`` are the vertices' parameters (default: arc length). The nearest vertex is
    found with a k-d tree and the segments either side of it are searched; the two end
    segments extend straight, so a point past an end gets a parameter past it (this is
    what lets the curve fit's refits grow the curve to the cloud's real ends).
    """
    pts = np.atleast_2d(np.asarray(pts, dtype=float))
    line = np.asarray(line, dtype=float)
    if len(line) < 3:  # two vertices: add the midpoint so that both sides exist
        line = np.vstack([line[0], line.mean(axis=0), line[-1]])
        params = None if params is None else np.array([params[0], np.mean(params), params[-1]])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    params = arc if params is None else np.asarray(params, dtype=float)
    _, j = cKDTree(line).query(pts)
    j = np.clip(j, 1, len(line) - 2)
    last = len(line) - 2
    best_u = np.empty(len(pts))
    best_s = np.empty(len(pts))
    best_d = np.full(len(pts), np.inf)
    for j0 in (j - 1, j):  # the segments either side of the nearest vertex
        a = line[j0]
        seg = line[j0 + 1] - a
        t = np.einsum("ij,ij->i", pts - a, seg) / np.maximum(np.einsum("ij,ij->i", seg, seg), 1e-300)
        t = np.clip(t, np.where(j0 == 0, -np.inf, 0.0), np.where(j0 == last, np.inf, 1.0))
        d = np.linalg.norm(a + t[:, None] * seg - pts, axis=1)
        better = d < best_d
        best_d[better] = d[better]
        best_u[better] = (params[j0] + t * (params[j0 + 1] - params[j0]))[better]
        best_s[better] = (arc[j0] + t * (arc[j0 + 1] - arc[j0]))[better]
    return best_u, best_s, best_d
