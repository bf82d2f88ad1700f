"""``simulate --figure``: the replay at every whole-link insertion, in its lumen.

The lumen's walls are drawn in the plane of the path (the two world axes with the most
spread), where the distance from the path equals the interpolated radius; the robot's points beyond the wall
are marked, with the frame's wall force and smallest clearance in the panel's title.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..fileio import atomic_savefig  # noqa: E402
from .chain import whole_link_frames  # noqa: E402


def plane_axes(points: np.ndarray) -> tuple[int, int, str, str]:
    """The two world axes with the most spread (planar paths live in x-z)."""
    spread = np.ptp(points, axis=0)
    a, b = sorted(np.argsort(spread)[-2:])
    names = "xyz"
    return a, b, f"{names[a]} [mm]", f"{names[b]} [mm]"


def _wall_field(tube, a: int, b: int, lo, hi, n: int = 160):
    """(x, y, R - d) on a grid of the (a, b) plane through the path [mm]: the wall is its
    zero contour (the lumen exactly as the replay sees it, ends and vertices included)."""
    x, y = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
    X, Y = np.meshgrid(x, y)
    pts = np.tile(np.mean(tube.points, axis=0), (X.size, 1))
    pts[:, a], pts[:, b] = 1e-3 * X.ravel(), 1e-3 * Y.ravel()
    pr = tube.project(pts)
    return X, Y, 1e3 * (pr.radius - pr.distance).reshape(X.shape)


def replay_figure(result, path_points_m, contact, link_length_m, n_links, out_path, title=""):
    frames = whole_link_frames(result.frames, link_length_m, n_links)
    steps = sorted(frames)
    if not steps or path_points_m is None:
        return
    P = 1e3 * np.asarray(path_points_m)
    a, b, la, lb = plane_axes(np.vstack([P] + [1e3 * frames[t].points_m for t in steps]))
    grid = None
    if contact is not None:
        every = np.vstack([P] + [1e3 * frames[t].points_m for t in steps])
        pad = 1e3 * float(np.max(contact.tube.radius)) + 1.0
        grid = _wall_field(contact.tube, a, b, every[:, [a, b]].min(axis=0) - pad, every[:, [a, b]].max(axis=0) + pad)
    fig, axes = plt.subplots(1, len(steps), figsize=(2.6 * len(steps), 3.4), sharex=True, sharey=True,
                             squeeze=False)
    for ax, t in zip(axes[0], steps):
        f = frames[t]
        pts = 1e3 * f.points_m
        if grid is not None:
            ax.contour(*grid, levels=[0.0], colors="0.45", linewidths=1.0)
        ax.plot(P[:, a], P[:, b], "k--", lw=1.0)
        ax.plot(pts[:, a], pts[:, b], "-", color="tab:red", lw=2.0)
        if f.contact_points:
            touch = pts[f.contact_points]
            ax.plot(touch[:, a], touch[:, b], "o", color="tab:blue", ms=5, label="touching the wall")
        head = f"t = {t}"
        if f.clearance_mm is not None:
            head += f": clearance {f.clearance_mm:.2f} mm"
            if f.contact_force_mN:
                head += f"\nwall {f.contact_force_mN:.2f} mN"
        ax.set_title(head, fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlabel(la)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(lb)
    if any(frames[t].contact_points for t in steps):
        for ax, t in zip(axes[0], steps):
            if frames[t].contact_points:
                ax.legend(fontsize=7, loc="best")
                break
    fig.suptitle(title or "replay in the lumen (walls grey, robot red, contacts blue)", fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, out_path, dpi=130)
    plt.close(fig)
