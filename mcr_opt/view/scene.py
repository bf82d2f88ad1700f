"""One self-contained HTML page of a solution's insertion, row by row (docs/viewer.md).

The page is a plotly figure with plotly.js inlined (no network needed to open it): the
desired path (its link points), the lumen as a translucent tube where there is one, the
robot's centreline at every schedule row (a slider and a play button step through the
rows), and the coil field as an arrow from the insertion point, its length the field's
magnitude over the largest of the schedule (so the arrow's change from row to row is
what the coils do). Each row's title gives the insertion, the field, the clearance (the
replay's, with a lumen) and the row's error: the mean distance of the robot's centreline
points from the path's smooth centreline (docs/replay.md, "Lumen and contact": the same
curve the lumen is built around). Everything is in the world (coil) frame, in mm.
"""

from __future__ import annotations

import numpy as np

from ..lumen import Tube, smooth_centerline

MM = 1e3
RING = 24  # vertices around the lumen tube
ROBOT_TRACE, FIELD_TRACE = 0, 1  # the animated traces, first so that frames name them by index


def row_errors_mm(frames_points, path_points_m) -> list[float]:
    """Per row, the mean distance [mm] of the robot's points (the origin left out) from
    the path's smooth centreline (the curve of :func:`mcr_opt.lumen.smooth_centerline`)."""
    curve, _ = smooth_centerline(path_points_m, 1.0)
    tube = Tube(curve, 1.0)
    out = []
    for pts in frames_points:
        free = np.asarray(pts, dtype=float).reshape(-1, 3)[1:]
        out.append(float(np.mean(tube.project(free).distance)) * MM if len(free) else 0.0)
    return out


def tube_mesh(path_points_m, radius_m):
    """(x, y, z, i, j, k) of a closed-side tube around the smooth centreline [mm]: rings
    of RING vertices in a parallel-transported frame (no twist from one ring to the next)."""
    curve, radius = smooth_centerline(path_points_m, radius_m)
    tangents = np.gradient(curve, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1)[:, None]
    seed = np.array([1.0, 0.0, 0.0]) if abs(tangents[0, 0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    normal = np.cross(tangents[0], seed)
    normal /= np.linalg.norm(normal)
    angles = np.linspace(0.0, 2 * np.pi, RING, endpoint=False)
    rings = []
    for c, t, r in zip(curve, tangents, radius):
        normal = normal - np.dot(normal, t) * t  # transport: the normal stays perpendicular
        normal /= np.linalg.norm(normal)
        binormal = np.cross(t, normal)
        rings.append(c + r * (np.cos(angles)[:, None] * normal + np.sin(angles)[:, None] * binormal))
    xyz = np.vstack(rings) * MM
    i, j, k = [], [], []
    for a in range(len(curve) - 1):
        for b in range(RING):
            p, q = a * RING + b, a * RING + (b + 1) % RING
            i += [p, q]
            j += [q, q + RING]
            k += [p + RING, p + RING]
    return xyz[:, 0], xyz[:, 1], xyz[:, 2], i, j, k


def _fmt(values, digits=2) -> str:
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


def figure(solution, simulation):
    """The plotly figure: static path and lumen, animated robot and field, one frame per row."""
    import plotly.graph_objects as go

    frames = simulation.frames
    points = [np.asarray(f["points_m"], dtype=float).reshape(-1, 3) * MM for f in frames]
    fields = np.array([f["field_T"] for f in frames], dtype=float) * MM  # mT
    path = solution.path_points_m
    errors = row_errors_mm([p / MM for p in points], path) if path is not None else [None] * len(frames)
    everything = np.vstack(points + ([path * MM] if path is not None else []))
    span = float(np.max(np.ptp(everything, axis=0))) or 10.0
    origin = np.asarray(solution.base_origin_m, dtype=float) * MM
    b_max = float(np.max(np.linalg.norm(fields, axis=1))) or 1.0
    arrow = 0.35 * span  # the arrow of the largest field of the schedule [mm]

    def field_xyz(B):
        tip = origin + B / b_max * arrow
        return [origin[0], tip[0]], [origin[1], tip[1]], [origin[2], tip[2]]

    def title(r):
        f = frames[r]
        clearance = f.get("clearance_mm")
        parts = [f"row {r + 1}/{len(frames)}: {f['insertion_m'] * MM:.1f} mm inserted",
                 f"B = {_fmt(fields[r], 1)} mT",
                 "clearance " + ("n/a (no lumen)" if clearance is None else f"{clearance:.2f} mm"),
                 "error " + ("n/a (no path)" if errors[r] is None else f"{errors[r]:.2f} mm")]
        return f"{solution.name or 'solution'}: " + "; ".join(parts)

    def robot_trace(r):
        p = points[r]
        return go.Scatter3d(x=p[:, 0], y=p[:, 1], z=p[:, 2], mode="lines", name="robot",
                            line={"width": 9, "color": "#c0392b"})

    def field_trace(r):
        x, y, z = field_xyz(fields[r])
        return go.Scatter3d(x=x, y=y, z=z, mode="lines+markers", name="field B (scaled)",
                            line={"width": 5, "color": "#8e44ad"},
                            marker={"size": [0, 5], "color": "#8e44ad", "symbol": "diamond"})

    data = [robot_trace(0), field_trace(0)]
    if path is not None:
        P = path * MM
        data.append(go.Scatter3d(x=P[:, 0], y=P[:, 1], z=P[:, 2], mode="lines+markers", name="desired path",
                                 line={"width": 3, "color": "black", "dash": "dash"},
                                 marker={"size": 3, "color": "black"}))
    if solution.lumen is not None and path is not None:
        x, y, z, i, j, k = tube_mesh(path, solution.lumen.radius_m)
        everything = np.vstack([everything, np.c_[x, y, z]])  # the axes hold the whole lumen
        data.append(go.Mesh3d(x=x, y=y, z=z, i=i, j=j, k=k, opacity=0.18, color="#3498db", name="lumen",
                              showlegend=True, hoverinfo="skip",
                              lighting={"ambient": 0.85, "diffuse": 0.2, "specular": 0.0}))
    anim = {"mode": "immediate", "frame": {"duration": 0, "redraw": True}, "transition": {"duration": 0}}
    steps = [{"method": "animate", "label": f"{f['insertion_m'] * MM:.0f}",
              "args": [[str(r)], anim]} for r, f in enumerate(frames)]
    lo, hi = everything.min(axis=0) - 0.1 * span, everything.max(axis=0) + 0.1 * span
    fig = go.Figure(
        data=data,
        frames=[go.Frame(name=str(r), data=[robot_trace(r), field_trace(r)], traces=[ROBOT_TRACE, FIELD_TRACE],
                         layout={"title": {"text": title(r)}}) for r in range(len(frames))],
        layout=go.Layout(
            title={"text": title(0), "font": {"size": 14}},
            scene={"xaxis": {"title": {"text": "x [mm]"}, "range": [lo[0], hi[0]]},
                   "yaxis": {"title": {"text": "y [mm]"}, "range": [lo[1], hi[1]]},
                   "zaxis": {"title": {"text": "z [mm]"}, "range": [lo[2], hi[2]]},
                   "aspectmode": "manual",
                   "aspectratio": dict(zip("xyz", (hi - lo) / float(np.max(hi - lo))))},
            margin={"l": 0, "r": 0, "t": 50, "b": 0},
            legend={"x": 0.01, "y": 0.98},
            updatemenus=[{"type": "buttons", "direction": "left", "x": 0.05, "y": 0.02, "xanchor": "left",
                          "buttons": [
                              {"label": "play", "method": "animate",
                               "args": [None, {**anim, "frame": {"duration": 120, "redraw": True},
                                               "fromcurrent": True}]},
                              {"label": "pause", "method": "animate", "args": [[None], anim]}]}],
            sliders=[{"active": 0, "steps": steps, "x": 0.2, "len": 0.78, "y": 0.02,
                      "currentvalue": {"prefix": "inserted [mm]: "}}],
        ))
    return fig


# plotly.js rejects the promise of an animation that a newer one interrupts (a slider
# click runs one on press and one on release; pause interrupts play) with no reason at
# all, and nothing in the page can catch it: such rejections are expected, not errors.
_QUIET_INTERRUPTS = """window.addEventListener('unhandledrejection', function (event) {
  if (event.reason === undefined) { event.preventDefault(); }
});"""


def page(solution, simulation) -> str:
    """The whole HTML page, plotly.js inlined."""
    html = figure(solution, simulation).to_html(include_plotlyjs=True, full_html=True, div_id="mcr-opt-view",
                                                config={"displaylogo": False})
    return html.replace("<head>", f"<head><script>{_QUIET_INTERRUPTS}</script>", 1)
