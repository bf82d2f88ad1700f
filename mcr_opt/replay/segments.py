"""The free part of the replay's segmented chain at one insertion, and the 1 mm arc
stations along it: the segmentation the replay uses (moment m/S and stiffness S k per
segment, a partial segment at the base while it emerges), shared by everything that
models the robot row by row outside the replay (the closed loop's twin, identification).
"""

from __future__ import annotations

import numpy as np


def arc_weights(lengths, spacing: float) -> np.ndarray:
    """W (n, n_points) with ``W @ chain_points`` the chain's points at arcs spacing, 2
    spacing, ... (linear along the straight segments, so exact)."""
    arc = np.concatenate([[0.0], np.cumsum(lengths)])
    n = int(np.floor(arc[-1] / spacing + 1e-9))
    W = np.zeros((n, len(arc)))
    for i in range(n):
        a = min(spacing * (i + 1), arc[-1])
        j = min(int(np.searchsorted(arc, a, side="right")) - 1, len(arc) - 2)
        t = (a - arc[j]) / (arc[j + 1] - arc[j])
        W[i, j], W[i, j + 1] = 1.0 - t, t
    return W


class FreeChain:
    """The free part of the segmented chain (base first) at one insertion; the same
    segmentation as the replay (moment m/S, stiffness S k, partial base segment)."""

    def __init__(self, design: ChainDesign, S: int):
        self.S = S
        self.n_total = design.n_links * S
        self.seg = design.link_length_m / S
        link_of = np.arange(self.n_total) // S
        self.k_seg = design.joint_stiffness[link_of] * S
        self.m_seg = design.moments_body_Am2[link_of] / S
        self.k_bar = design.k_bar

    def layout(self, insertion: float):
        """(n_free, f) for an insertion: segments out and the base segment's fraction."""
        x = insertion / self.seg
        n = int(np.ceil(x - 1e-9))
        if n <= 0:
            return 0, 1.0
        n = min(n, self.n_total)
        return n, float(np.clip(x - (n - 1), 1e-6, 1.0))

    def arrays(self, n: int, f: float):
        idx = np.arange(self.n_total - n, self.n_total)
        k, m = self.k_seg[idx].copy(), self.m_seg[idx].copy()
        lengths = np.full(n, self.seg)
        if n:
            k[0] /= f
            m[0] *= f
            lengths[0] *= f
        return k, m, lengths

    def grow(self, q, n: int) -> np.ndarray:
        """q with straight new segments prepended at the base (emerging), or trimmed."""
        q = np.asarray(q, dtype=float).reshape(-1, 3)
        if n > len(q):
            return np.vstack([np.zeros((n - len(q), 3)), q])
        return q[len(q) - n:]


