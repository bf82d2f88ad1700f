"""``robustness.png``: where the robot ends up on a real rig, and how often.

Left, the x-z view (the named paths are planar in x-z; the base frame's insertion runs
along +z): the desired path dashed, every Monte-Carlo draw's replayed shape at full
insertion as a thin translucent line coloured by that draw's mean error, the nominal
replay bold and the worst scenario's shape in red. Right, the histogram of the draws'
mean errors with the nominal, the median and the 95th percentile marked, and every
scenario's error as a tick along the top; without draws, the scenarios as bars.
"""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .evaluate import Robustness  # noqa: E402

X, Z = 0, 2


def figure_png(rb: Robustness, title: str = "") -> bytes:
    """The figure as PNG bytes (rendered before anything is written: outputs stay atomic)."""
    fig, (ax, hx) = plt.subplots(1, 2, figsize=(11.5, 4.8), gridspec_kw={"width_ratios": [1.05, 1]})
    try:
        _shapes(ax, rb, fig)
        if rb.draws:
            _histogram(hx, rb)
        else:
            _scenario_bars(hx, rb)
        fig.suptitle(title or "robustness", fontsize=11)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=130)
        return buf.getvalue()
    finally:
        plt.close(fig)


def _shapes(ax, rb: Robustness, fig):
    P = 1e3 * rb.path_points_m
    errs = np.array([r.mean_error_mm for r in rb.draws])
    if len(errs):
        norm = matplotlib.colors.Normalize(vmin=float(np.min(errs)), vmax=max(float(np.max(errs)),
                                                                               float(np.min(errs)) + 1e-3))
        cmap = plt.get_cmap("viridis")
        alpha = float(np.clip(12.0 / len(errs), 0.12, 0.6))
        for r in sorted(rb.draws, key=lambda r: r.mean_error_mm):  # the bad ones drawn last, on top
            pts = 1e3 * r.final_points_m
            ax.plot(pts[:, X], pts[:, Z], "-", color=cmap(norm(r.mean_error_mm)), lw=0.7, alpha=alpha)
        sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(sm, ax=ax, fraction=0.046, pad=0.02).set_label("draw's mean error [mm]")
    worst = rb.worst_scenario
    if not worst.condition.is_nominal:
        pts = 1e3 * worst.final_points_m
        ax.plot(pts[:, X], pts[:, Z], "-", color="tab:red", lw=1.6,
                label=f"worst scenario: {worst.condition.label} ({worst.mean_error_mm:.2f} mm)")
    nom = 1e3 * rb.nominal.final_points_m
    ax.plot(nom[:, X], nom[:, Z], "-", color="black", lw=2.6, label=f"nominal ({rb.nominal.mean_error_mm:.2f} mm)")
    ax.plot(P[:, X], P[:, Z], "--", color="tab:orange", lw=1.8, label="desired path")
    ax.plot(P[1:, X], P[1:, Z], "s", color="tab:orange", ms=5, mfc="none")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("z [mm]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    n = len(rb.draws)
    ax.set_title("shape at full insertion, x-z view [mm]" + (f" ({n} draws)" if n else ""), fontsize=9)


def _histogram(hx, rb: Robustness):
    errs = np.array([r.mean_error_mm for r in rb.draws])
    mc = rb.monte_carlo
    hx.hist(errs, bins=min(40, max(10, len(errs) // 5)), color="0.6", edgecolor="white")
    marks = [(rb.nominal.mean_error_mm, "black", "-", "nominal"), (mc["median_mm"], "tab:blue", "--", "median"),
             (mc["p95_mm"], "tab:red", "--", "95th percentile")]
    for x, color, ls, name in marks:
        hx.axvline(x, color=color, ls=ls, lw=1.6, label=f"{name} {x:.2f} mm")
    top = hx.get_ylim()[1]
    for i, r in enumerate(rb.scenarios):
        hx.plot([r.mean_error_mm], [top * 0.97], "v", color="tab:purple", ms=5, alpha=0.7,
                label="scenarios (one error at a time)" if i == 0 else None)
    hx.set_xlabel("mean spatial error over design steps [mm]")
    hx.set_ylabel("draws")
    hx.set_title(f"Monte-Carlo: {len(errs)} draws, stable in {100 * mc['fraction_stable']:.0f} %", fontsize=9)
    hx.legend(fontsize=7, loc="best", framealpha=0.85)
    hx.grid(alpha=0.3)


def _scenario_bars(hx, rb: Robustness):
    labels = [r.condition.label for r in rb.scenarios]
    errs = [r.mean_error_mm for r in rb.scenarios]
    colors = ["tab:blue" if r.stable else "tab:red" for r in rb.scenarios]
    y = np.arange(len(labels))
    hx.barh(y, errs, color=colors)
    hx.set_yticks(y, labels, fontsize=7)
    hx.invert_yaxis()
    hx.set_xlabel("mean spatial error over design steps [mm]")
    hx.set_title("scenarios (red: unstable somewhere); no Monte-Carlo draws", fontsize=9)
    hx.grid(alpha=0.3, axis="x")
