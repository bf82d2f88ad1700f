"""The rows' stability function: the spectral soft minimum of the energy Hessian's
eigenvalues, against numpy's full eigendecomposition of the dense Hessian and central
differences, also where the two smallest eigenvalues cross."""

import numpy as np
import pytest

from mcr_opt import model
from mcr_opt.design.stability import spectral_soft_min, stability_gradients
from mcr_opt.simulate.replay import new_evaluator


def _chain(rng, n):
    q = 0.3 * rng.normal(size=(n, 3))
    m = 1e-4 * rng.normal(size=(n, 3))
    k = np.tile([4e-5, 4e-5, 1.6e-3], (n, 1)) * (1 + 0.2 * rng.random((n, 3)))
    B = 0.02 * rng.normal(size=3)
    return q, m, k, B


def _numpy_soft_min(q, m, k, B, tau):
    """Independent: numpy's dense Hessian, every eigenvalue, the soft minimum over all."""
    w = np.linalg.eigvalsh(model.energy_derivatives(q, k.reshape(-1), m, B)[2])
    return w[0] - tau * np.log(np.sum(np.exp(-(w - w[0]) / tau))), w


def _ours(q, m, k, B, tau):
    H = new_evaluator().derivatives(q, k, m, B)[2]
    spectrum = spectral_soft_min(H, tau)
    grads = stability_gradients(len(q), False, [(None, k, m, B, q)], [spectrum], lambda r: ())[0]
    return spectrum[0], grads


@pytest.mark.parametrize("n", [1, 4, 9])
def test_soft_min_matches_numpy_bounds_the_eigenvalue_and_has_the_right_gradient(n):
    rng = np.random.default_rng(n)
    q, m, k, B = _chain(rng, n)
    tau = 2e-6
    s_np, w = _numpy_soft_min(q, m, k, B, tau)
    assert w[0] > 0  # a stable chain, as the replay returns
    s, (ds_dq, ds_dm, ds_dB) = _ours(q, m, k, B, tau)
    assert s == pytest.approx(s_np, rel=1e-7)
    assert w[0] - tau * np.log(w.size) - 1e-15 <= s <= w[0] + 1e-15
    _check_gradient(q, m, k, B, tau, ds_dq, ds_dm, ds_dB)


def test_smooth_where_the_two_smallest_eigenvalues_cross():
    """A straight chain with its moments and the field along its axis and equal bending
    stiffnesses about x and y: the two smallest eigenvalues are equal (a crossing, where
    the smallest eigenvalue alone has a kink). The soft minimum and its gradient in the
    moments and the field are still numpy's and the central differences'."""
    n = 3
    q = np.zeros((n, 3))
    m = np.tile([0.0, 0.0, 1e-4], (n, 1)) * np.arange(1, n + 1)[:, None]
    k = np.tile([4e-5, 4e-5, 1.6e-3], (n, 1))
    B = np.array([0.0, 0.0, 0.02])
    w = np.linalg.eigvalsh(model.energy_derivatives(q, k.reshape(-1), m, B)[2])
    assert w[0] > 0 and w[1] - w[0] < 1e-9 * w[0]  # stable, and a crossing
    tau = 2e-6
    s, grads = _ours(q, m, k, B, tau)
    assert s == pytest.approx(_numpy_soft_min(q, m, k, B, tau)[0], rel=1e-9)
    _check_gradient(q, m, k, B, tau, *grads, names=("m", "B"))


def _check_gradient(q, m, k, B, tau, ds_dq, ds_dm, ds_dB, names=("q", "m", "B")):
    h = 1e-6
    for name, grad in (("q", ds_dq), ("m", ds_dm), ("B", ds_dB)):
        if name not in names:
            continue
        args = {"q": q, "m": m, "B": B}
        x = args[name]
        fd = np.zeros(x.size)
        scale = h * max(np.max(np.abs(x)), 1e-3)
        for i in range(x.size):
            d = np.zeros(x.size)
            d[i] = scale
            plus = dict(args, **{name: (x.reshape(-1) + d).reshape(x.shape)})
            minus = dict(args, **{name: (x.reshape(-1) - d).reshape(x.shape)})
            fd[i] = (_numpy_soft_min(plus["q"], plus["m"], k, plus["B"], tau)[0]
                     - _numpy_soft_min(minus["q"], minus["m"], k, minus["B"], tau)[0]) / (2 * scale)
        assert np.max(np.abs(np.asarray(grad).reshape(-1) - fd)) <= 1e-5 * max(np.max(np.abs(fd)), 1e-12), name
