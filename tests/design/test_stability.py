"""The rows' stability function, the softness (a spectral penalty of the energy Hessian's
eigenvalues below the band top), against numpy's full eigendecomposition of the dense
Hessian and central differences, also where the two smallest eigenvalues cross."""

import numpy as np
import pytest

from mcr_opt import model
from mcr_opt.design.stability import softness, spectral_gradients
from mcr_opt.replay.chain import new_evaluator


def _chain(rng, n):
    q = 0.3 * rng.normal(size=(n, 3))
    m = 1e-4 * rng.normal(size=(n, 3))
    k = np.tile([4e-5, 4e-5, 1.6e-3], (n, 1)) * (1 + 0.2 * rng.random((n, 3)))
    B = 0.02 * rng.normal(size=3)
    return q, m, k, B


def _numpy_softness(q, m, k, B, margin, top):
    """Independent: numpy's dense Hessian, every eigenvalue, the penalty summed over all."""
    w = np.linalg.eigvalsh(model.energy_derivatives(q, k.reshape(-1), m, B)[2])
    return float(np.sum(np.maximum(top - w, 0.0) ** 3)) / (top - margin) ** 3, w


def _ours(q, m, k, B, margin, top):
    H = new_evaluator().derivatives(q, k, m, B)[2]
    spectrum = softness(H, margin, top)
    grads = spectral_gradients(len(q), False, [(None, k, m, B, q)], [spectrum], lambda r: ())[0]
    return spectrum[0], grads


def _band(w):
    """A margin and band top that put the two smallest eigenvalues inside the band."""
    top = 0.5 * (w[1] + w[2]) if len(w) > 2 else 1.5 * w[-1]
    return 0.5 * w[0], top


@pytest.mark.parametrize("n", [2, 4, 9])
def test_softness_matches_numpy_bounds_the_eigenvalues_and_has_the_right_gradient(n):
    rng = np.random.default_rng(n)
    q, m, k, B = _chain(rng, n)
    w = np.linalg.eigvalsh(model.energy_derivatives(q, k.reshape(-1), m, B)[2])
    assert w[0] > 0  # a stable chain, as the replay returns
    margin, top = _band(w)
    c, (dc_dq, dc_dm, dc_dB) = _ours(q, m, k, B, margin, top)
    assert c == pytest.approx(_numpy_softness(q, m, k, B, margin, top)[0], rel=1e-8)
    assert 0 < c < 1  # every eigenvalue above the margin: below the bound
    _check_gradient(q, m, k, B, margin, top, dc_dq, dc_dm, dc_dB)


def test_softness_is_above_one_below_the_margin_and_zero_above_the_band():
    rng = np.random.default_rng(11)
    q, m, k, B = _chain(rng, 5)
    w = np.linalg.eigvalsh(model.energy_derivatives(q, k.reshape(-1), m, B)[2])
    H = new_evaluator().derivatives(q, k, m, B)[2]
    assert softness(H, 1.1 * w[0], 2.0 * w[0])[0] > 1.0  # the smallest eigenvalue below the margin
    assert softness(H, 0.4 * w[0], 0.9 * w[0])[0] == 0.0  # every eigenvalue above the band
    # a row whose known smallest eigenvalue is above the band is skipped, to the same value
    assert softness(H, 0.4 * w[0], 0.9 * w[0], lowest=w[0])[0] == 0.0


def test_smooth_where_the_two_smallest_eigenvalues_cross():
    """A straight chain with its moments and the field along its axis and equal bending
    stiffnesses about x and y: the two smallest eigenvalues are equal (a crossing, where
    the smallest eigenvalue alone has a kink). The softness and its gradient in the
    moments and the field are still numpy's and the central differences'."""
    n = 3
    q = np.zeros((n, 3))
    m = np.tile([0.0, 0.0, 1e-4], (n, 1)) * np.arange(1, n + 1)[:, None]
    k = np.tile([4e-5, 4e-5, 1.6e-3], (n, 1))
    B = np.array([0.0, 0.0, 0.02])
    w = np.linalg.eigvalsh(model.energy_derivatives(q, k.reshape(-1), m, B)[2])
    assert w[0] > 0 and w[1] - w[0] < 1e-9 * w[0]  # stable, and a crossing
    margin, top = 0.5 * w[0], 1.5 * w[1]
    c, grads = _ours(q, m, k, B, margin, top)
    assert c == pytest.approx(_numpy_softness(q, m, k, B, margin, top)[0], rel=1e-9)
    _check_gradient(q, m, k, B, margin, top, *grads, names=("m", "B"))


def _check_gradient(q, m, k, B, margin, top, dc_dq, dc_dm, dc_dB, names=("q", "m", "B")):
    h = 1e-6
    for name, grad in (("q", dc_dq), ("m", dc_dm), ("B", dc_dB)):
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
            fd[i] = (_numpy_softness(plus["q"], plus["m"], k, plus["B"], margin, top)[0]
                     - _numpy_softness(minus["q"], minus["m"], k, minus["B"], margin, top)[0]) / (2 * scale)
        assert np.max(np.abs(np.asarray(grad).reshape(-1) - fd)) <= 1e-5 * max(np.max(np.abs(fd)), 1e-12), name
