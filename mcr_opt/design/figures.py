"""Figures of a design: shapes (paper Fig. 8), magnetization (Fig. 1), fields, ramp."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402,F401 - MaxNLocator
import numpy as np  # noqa: E402

from ..fileio import atomic_savefig  # noqa: E402
from ..replay.figure import plane_axes  # noqa: E402
from ..replay.chain import whole_link_frames  # noqa: E402


def shapes_figure(path_points_m, replay, link_length_m, n_links, out_path, title=""):
    """Desired path and replayed robot at every design step, one panel per step."""
    frames = whole_link_frames(replay.frames, link_length_m, n_links)
    steps = sorted(frames)
    P = 1e3 * np.asarray(path_points_m)
    allpts = np.vstack([P] + [1e3 * frames[t].points_m for t in steps])
    a, b, la, lb = plane_axes(allpts)
    # constrained layout and a tight bounding box: the x labels of narrow panels are never cut
    fig, axes = plt.subplots(1, len(steps), figsize=(2.6 * len(steps), 3.4), sharex=True, sharey=True,
                             squeeze=False, layout="constrained")
    S = replay.segments_per_link
    for ax, t, err in zip(axes[0], steps, replay.step_mean_error_mm):
        pts = 1e3 * frames[t].points_m
        ax.plot(P[:t + 1, a], P[:t + 1, b], "k--", lw=1.2, label="desired")
        ax.plot(P[1:t + 1, a], P[1:t + 1, b], "ks", ms=4, mfc="none")
        ax.plot(pts[:, a], pts[:, b], "-", color="tab:red", lw=2.2, label="replay")
        ax.plot(pts[S::S, a], pts[S::S, b], "o", color="tab:red", ms=3.5)
        ax.set_title(f"t = {t}: {err:.2f} mm", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xlabel(la)
        ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(4))
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(lb)
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle(title or "desired path (black) and replayed robot (red)", fontsize=10)
    atomic_savefig(fig, out_path, dpi=130, bbox_inches="tight")
    plt.close(fig)


def magnetization_figure(directions, link_length_m, out_path, title=""):
    """Body-frame magnetization arrows along the undeformed (straight) body, as Fig. 1: a
    projection on the body x-z plane (the body y part printed beside each arrow)."""
    d = np.asarray(directions, dtype=float)
    n = len(d)
    l_mm = 1e3 * link_length_m
    z = (np.arange(n) + 0.5) * l_mm
    fig, ax = plt.subplots(figsize=(max(4.0, 1.3 * n), 2.8))
    ax.add_patch(plt.Rectangle((0, -1.0), n * l_mm, 2.0, color="0.85", zorder=0))
    for i in range(1, n):
        ax.axvline(i * l_mm, color="0.6", lw=0.8, zorder=1)
    scale = 0.42 * l_mm
    # body z runs to the right, body x up (the view of paper Fig. 1)
    ax.quiver(z, np.zeros(n), d[:, 2] * scale, d[:, 0] * scale, color="tab:purple",
              angles="xy", scale_units="xy", scale=1, width=0.012, zorder=3)
    for i in range(n):  # the out-of-plane (body y) part cannot be drawn in this view: print it
        if abs(d[i, 1]) > 0.02:
            ax.text(z[i], -0.5 * l_mm, f"y {d[i, 1]:+.2f}", ha="center", fontsize=7, color="tab:purple")
    ax.set_xlim(-0.05 * l_mm, (n + 0.05) * l_mm)
    ax.set_ylim(-0.6 * l_mm, 0.6 * l_mm)
    ax.set_aspect("equal")
    ax.set_xlabel("body z (distance from base) [mm]")
    ax.set_ylabel("body x [mm]")
    ax.set_title((title or "magnetization directions (link 0 = proximal)")
                 + "\nprojection on the body x-z plane; body y component printed where not zero", fontsize=9)
    fig.tight_layout()
    atomic_savefig(fig, out_path, dpi=130)
    plt.close(fig)


def fields_figure(schedule, link_length_m, max_field_T, out_path, title=""):
    """Field components along the insertion, with the coil limit and design steps."""
    s = 1e3 * np.array([row[0] for row in schedule])
    B = 1e3 * np.array([row[1] for row in schedule])
    fig, ax = plt.subplots(figsize=(6.4, 3.2))
    for a, c in zip(range(3), ("tab:red", "tab:green", "tab:blue")):
        ax.step(s, B[:, a], where="post", color=c, label=f"B{'xyz'[a]}")
    for lim in (-1e3 * max_field_T, 1e3 * max_field_T):
        ax.axhline(lim, color="k", ls=":", lw=0.8)
    for t in range(1, int(round(s[-1] / (1e3 * link_length_m))) + 1):
        ax.axvline(t * 1e3 * link_length_m, color="0.7", lw=0.8)
    ax.set_xlabel("insertion [mm]")
    ax.set_ylabel("field [mT]")
    ax.legend(fontsize=8, ncol=3)
    ax.grid(alpha=0.3)
    ax.set_title(title or "schedule: field held after each row", fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, out_path, dpi=130)
    plt.close(fig)


def ramp_figure(ramp: dict, out_path):
    """Tip bend and twist against field for both materials (paper Fig. 4)."""
    B = ramp["field_mT"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(8.5, 3.2))
    for mat, c in zip(ramp["materials"], ("tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple")):
        lab = f"Ex {mat['moduli_Pa'][0] / 1e3:.0f} kPa, Ez {mat['moduli_Pa'][2] / 1e3:.0f} kPa"
        ax1.plot(B, mat["tip_bend_deg"], "-o", ms=3, color=c, label=lab)
        ax2.plot(B, mat["tip_twist_deg"], "-o", ms=3, color=c, label=lab)
    ax1.set_xlabel("field [mT]")
    ax1.set_ylabel("tip bend [deg]")
    ax2.set_xlabel("field [mT]")
    ax2.set_ylabel("tip twist (sum qz) [deg]")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    atomic_savefig(fig, out_path, dpi=130)
    plt.close(fig)
