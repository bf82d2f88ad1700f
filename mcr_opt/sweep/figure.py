"""The heat map: one panel per mapped metric over (Ez/Ex, field limit or bending modulus)."""

from __future__ import annotations

import numpy as np

from ..fileio import atomic_savefig
from .spec import METRICS, SECOND_AXES, SweepSpec
from .study import metric_grid


def heatmap(spec: SweepSpec, rows: list[dict], path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(spec.maps)
    cols = min(n, 2)
    rows_ = -(-n // cols)
    fig, axes = plt.subplots(rows_, cols, squeeze=False,
                             figsize=(cols * (2.6 + 0.9 * len(spec.second_values)), rows_ * (1.6 + 0.5 * len(spec.ez_over_ex))))
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    for ax, metric in zip(axes.flat, spec.maps):
        grid = metric_grid(spec, rows, metric)
        # categorical axes: the grid values are chosen by hand and need not be evenly spaced
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis_r" if metric != "stable_throughout"
                       else "RdYlGn", vmin=0 if metric == "stable_throughout" else None,
                       vmax=1 if metric == "stable_throughout" else None)
        ax.set_xticks(range(len(spec.second_values)), [f"{b:g}" for b in spec.second_values])
        ax.set_yticks(range(len(spec.ez_over_ex)), [f"{r:g}" for r in spec.ez_over_ex])
        ax.set_xlabel(SECOND_AXES[spec.second_axis])
        ax.set_ylabel("braid Ez / Ex")
        ax.set_title(METRICS[metric], fontsize=9)
        for (i, j), v in np.ndenumerate(grid):
            text = "n/a" if not np.isfinite(v) else (("yes" if v else "no") if metric == "stable_throughout"
                                                     else f"{v:.3g}")
            ax.text(j, i, text, ha="center", va="center", fontsize=8, color="w",
                    bbox={"facecolor": "k", "alpha": 0.3, "lw": 0, "pad": 1})
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.suptitle(f"{spec.name}: {spec.problem.name} ({spec.problem.formulation}, {spec.problem.starts} starts)",
                 fontsize=10)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)
    plt.close(fig)
