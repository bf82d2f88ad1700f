"""The rows' stability function: the soft minimum of the Hessian's LDL^T pivots, against
numpy's Cholesky factor of the dense Hessian and central differences."""

import numpy as np
import pytest

from mcr_opt import model
from mcr_opt.design.pivots import pivot_softmin


def _chain(rng, n):
    q = 0.3 * rng.normal(size=(n, 3))
    m = 1e-4 * rng.normal(size=(n, 3))
    k = np.tile([4e-5, 4e-5, 1.6e-3], (n, 1)) * (1 + 0.2 * rng.random((n, 3)))
    B = 0.02 * rng.normal(size=3)
    return q, m, k, B


def _numpy_softmin(q, m, k, B, tau):
    """Independent: the dense Hessian, numpy's Cholesky, pivots D_e = L_ee^2."""
    H = model.energy_derivatives(q, k.reshape(-1), m, B)[2]
    D = np.diag(np.linalg.cholesky(H)) ** 2
    low = D.min()
    return low - tau * np.log(np.sum(np.exp(-(D - low) / tau))), D, np.linalg.eigvalsh(H)[0]


@pytest.mark.parametrize("n", [1, 4, 9])
def test_pivot_softmin_matches_numpy_and_bounds_the_eigenvalue(n):
    rng = np.random.default_rng(n)
    q, m, k, B = _chain(rng, n)
    tau = 2e-6
    s_np, D, lam = _numpy_softmin(q, m, k, B, tau)
    assert lam > 0  # a stable chain, as the replay returns
    fn = pivot_softmin(n)
    s, ds_dq, ds_dm, ds_dB = (np.array(o).reshape(-1) for o in fn(q.reshape(-1), m.reshape(-1), k.reshape(-1), B, tau))
    assert s[0] == pytest.approx(s_np, rel=1e-9)
    assert s[0] <= D.min() + 1e-15 and s[0] >= D.min() - tau * np.log(D.size) - 1e-15
    assert D.min() >= lam * (1 - 1e-9)  # every pivot bounds the smallest eigenvalue from above
    h = 1e-6
    for x, grad, shape in ((q, ds_dq, q.shape), (m, ds_dm, m.shape), (B, ds_dB, B.shape)):
        fd = np.zeros(x.size)
        scale = h * max(np.max(np.abs(x)), 1e-3)
        for i in range(x.size):
            d = np.zeros(x.size)
            d[i] = scale
            args = {"q": q, "m": m, "B": B}
            name = next(key for key, v in args.items() if v is x)
            plus = dict(args, **{name: (x.reshape(-1) + d).reshape(shape)})
            minus = dict(args, **{name: (x.reshape(-1) - d).reshape(shape)})
            fd[i] = (_numpy_softmin(plus["q"], plus["m"], k, plus["B"], tau)[0]
                     - _numpy_softmin(minus["q"], minus["m"], k, minus["B"], tau)[0]) / (2 * scale)
        assert np.max(np.abs(grad - fd)) <= 1e-5 * max(np.max(np.abs(fd)), 1e-12)


def test_padding_leaves_the_soft_minimum_unchanged():
    """A short chain padded with zero angles and moments and a large stiffness: the padded
    pivots are that stiffness and drop out (how the model evaluates every row with one Function)."""
    rng = np.random.default_rng(7)
    q, m, k, B = _chain(rng, 3)
    tau = 2e-6
    short = float(pivot_softmin(3)(q.reshape(-1), m.reshape(-1), k.reshape(-1), B, tau)[0])
    pad = lambda a, v: np.concatenate([a.reshape(-1), np.full(9, v)])
    padded = float(pivot_softmin(6)(pad(q, 0.0), pad(m, 0.0), pad(k, 1.0), B, tau)[0])
    assert padded == pytest.approx(short, rel=1e-12)
