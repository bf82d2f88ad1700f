"""The structured chain Hessian (mcr_opt/replay/semiseparable.py, _chain_kernel.c)
against dense numpy: the model's energy, gradient and Hessian (mcr_opt.model, itself
checked against finite differences and CasADi in test_model.py), numpy.linalg.solve,
numpy's Cholesky, eigvalsh and the inertia it implies; and the replay through it against
the replay through the dense LAPACK path (docs/replay.md)."""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest

from mcr_opt import model
from mcr_opt.replay import kernel
from mcr_opt.replay.lapack import DenseChain
from mcr_opt.replay.chain import ChainDesign, replay
from mcr_opt.replay.semiseparable import EIG_RTOL, KernelChain

replay_module = importlib.import_module("mcr_opt.replay.chain")

LIB = kernel.load()
needs_kernel = pytest.mark.skipif(LIB is None, reason="no C compiler: the replay runs its dense path")

SEEDS = range(6)
EVAL_RTOL = 1e-12  # kernel vs model: the same sums in another order (round-off only)
SOLVE_RTOL = 1e-10  # relative to cond(H) eps: these chains have cond < 1e4
EQUILIBRIUM_ATOL_RAD = 1e-9  # the brief: the same equilibria within 1e-9 rad


def random_chain(seed, n=30, field=1.0, stiff=(0.5, 2.0)):
    """Joint angles, stiffness, body moments and field of a random n-joint chain
    (dimensionless: a field of order 1 makes the magnetic terms comparable to k)."""
    rng = np.random.default_rng(seed)
    q = rng.normal(0.0, 0.5, (n, 3))
    k = rng.uniform(*stiff, (n, 3))
    m = rng.normal(0.0, 1.0 / n, (n, 3))
    B = field * rng.normal(0.0, 1.0, 3)
    return q, k, m, B


def dense(hess) -> np.ndarray:
    return replay_module._mirror(hess.dense_lower())


@needs_kernel
@pytest.mark.parametrize("seed", SEEDS)
def test_kernel_evaluation_matches_model(seed):
    q, k, m, B = random_chain(seed)
    ev = KernelChain(LIB)
    U, g, hess = ev.derivatives(q, k, m, B)
    U_ref, g_ref, H_ref = model.energy_derivatives(q, k, m, B)
    scale = np.max(np.abs(H_ref))
    assert U == pytest.approx(U_ref, rel=EVAL_RTOL, abs=EVAL_RTOL * scale)
    np.testing.assert_allclose(g, g_ref, rtol=0, atol=EVAL_RTOL * scale)
    np.testing.assert_allclose(dense(hess), H_ref, rtol=0, atol=EVAL_RTOL * scale)
    assert ev.energy(q, k, m, B) == pytest.approx(model.energy(q, k, m, B), rel=EVAL_RTOL, abs=EVAL_RTOL * scale)
    lengths = np.random.default_rng(seed).uniform(0.5, 1.5, len(q))
    np.testing.assert_allclose(ev.points(q, lengths), model.chain_points(q, lengths), rtol=0, atol=1e-13)
    x = np.random.default_rng(seed + 100).normal(size=3 * len(q))
    np.testing.assert_allclose(hess.product(x), H_ref @ x, rtol=0, atol=EVAL_RTOL * scale * np.sum(np.abs(x)))
    # the same arrays again, changed in place, and as lists: the kernel reads the new values
    B *= -0.5
    k[0] *= 2.0
    for args in ((q, k, m, B), (q.tolist(), k.tolist(), m.tolist(), B.tolist())):
        np.testing.assert_allclose(ev.derivatives(*args)[1], model.energy_gradient(q, k, m, B)[1],
                                   rtol=0, atol=EVAL_RTOL * scale)
    with pytest.raises(ValueError):  # the kernel would read past the end
        ev.derivatives(q, k[:-1], m, B)


@needs_kernel
@pytest.mark.parametrize("n", [30, 150])
@pytest.mark.parametrize("seed", SEEDS)
def test_pivots_and_solve_against_dense_cholesky(seed, n):
    q, k, m, B = random_chain(seed, n=n, field=3.0 / n)
    _, _, hess = KernelChain(LIB).derivatives(q, k, m, B)
    H = dense(hess)
    assert np.linalg.eigvalsh(H)[0] > 0  # this chain is a positive definite case
    assert hess.positive_definite
    L = np.linalg.cholesky(H)
    np.testing.assert_allclose(hess.pivots, np.diag(L) ** 2, rtol=1e-12)
    rhs = np.random.default_rng(seed).normal(size=len(H))
    x = hess.solve(rhs)
    x_ref = np.linalg.solve(H, rhs)
    cond = np.linalg.cond(H)
    assert cond < 1e4
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=SOLVE_RTOL * np.max(np.abs(x_ref)))
    assert np.max(np.abs(H @ x - rhs)) < 1e-12 * np.max(np.abs(H)) * np.max(np.abs(x))


@needs_kernel
@pytest.mark.parametrize("seed", SEEDS)
def test_inertia_counts_negative_eigenvalues(seed):
    """Sylvester's law of inertia: as many non-positive pivots of H - mu I as eigenvalues
    below mu, for indefinite chains and for shifts between the eigenvalues."""
    q, k, m, B = random_chain(seed, n=30, field=30.0)
    _, _, hess = KernelChain(LIB).derivatives(q, k, m, B)
    w = np.linalg.eigvalsh(dense(hess))
    assert w[0] < 0 < w[-1]  # an indefinite case
    assert hess.non_positive_pivots == np.sum(w < 0)
    assert not hess.positive_definite
    rng = np.random.default_rng(seed)
    for j in rng.choice(len(w) - 1, 8, replace=False):
        mu = 0.5 * (w[j] + w[j + 1])
        if w[j + 1] - w[j] > 1e-8 * np.max(np.abs(w)):
            assert hess.inertia(mu)[0] == j + 1


@needs_kernel
@pytest.mark.parametrize("field", [0.0, 0.3, 3.0, 30.0])
@pytest.mark.parametrize("seed", SEEDS)
def test_min_eigenvalue_against_eigvalsh(seed, field):
    q, k, m, B = random_chain(seed, n=30, field=field)
    _, _, hess = KernelChain(LIB).derivatives(q, k, m, B)
    H = dense(hess)
    lam_ref = np.linalg.eigvalsh(H)[0]
    lam, _, counts = hess.min_eigenpair()
    tol = max(EIG_RTOL * abs(lam_ref), 8 * np.finfo(float).eps * np.linalg.norm(H))
    assert abs(lam - lam_ref) <= 2 * tol + 1e-14 * np.linalg.norm(H), (lam, lam_ref)
    assert counts <= 200  # a certificate or a bounded bisection


@needs_kernel
@pytest.mark.parametrize("field", [0.1, 30.0])
@pytest.mark.parametrize("seed", SEEDS[:3])
def test_min_eigenvalue_from_adversarial_start_vectors(seed, field):
    """A start vector only saves iterations: from another eigenvalue's exact eigenvector
    (no component along the lowest), from vectors zero on most joints, and from zero,
    the result is the smallest eigenvalue, in a bounded number of counts."""
    q, k, m, B = random_chain(seed, n=30, field=field)
    _, _, hess = KernelChain(LIB).derivatives(q, k, m, B)
    H = dense(hess)
    w, V = np.linalg.eigh(H)
    tol = max(EIG_RTOL * abs(w[0]), 8 * np.finfo(float).eps * np.linalg.norm(H))
    starts = [V[:, 1], V[:, len(w) // 2], V[:, -1], np.zeros(len(w)), np.eye(len(w))[0], np.eye(len(w))[-1]]
    for start in starts:
        lam, _, counts = hess.min_eigenpair(start=start)
        assert abs(lam - w[0]) <= 2 * tol + 1e-14 * np.linalg.norm(H), (lam, w[0])
        assert counts < 250


@needs_kernel
def test_min_eigenvalue_of_a_near_pair_from_a_warm_start():
    """A replay frame (the pancreatic duct's second row, 2 segments): the lowest pair 1e-5
    apart, started from the last frame's eigenvector padded at the base, which leans to
    the upper one. A shift just below the Rayleigh quotient then gains little per step;
    the search must still reach the lowest eigenvalue in a bounded number of counts."""
    q = np.array([[1.1230402173699946e-10, -2.2036866289294090e-04, -3.8920289696966043e-13],
                  [5.6164724304411600e-11, -1.1021268595916945e-04, -1.9465111748311942e-13]])
    k = np.tile([0.00039269908169872, 0.00039269908169872, 0.01570796326794897], (2, 1))
    m = np.tile([-7.9612125131517892e-06, 1.2578982103632831e-11, -2.3548491215245179e-04], (2, 1))
    B = np.array([2.1227721890379301e-04, 4.8065617296366294e-11, 8.5093339442721670e-04])
    start = np.array([0.0, 0.0, 0.0, 4.546678639229472e-06, 9.999999999896638e-01, -6.561245118228917e-13])
    _, _, hess = KernelChain(LIB).derivatives(q, k, m, B)
    w = np.linalg.eigvalsh(dense(hess))
    assert w[1] - w[0] > 1e3 * EIG_RTOL * w[0]
    lam, _, counts = hess.min_eigenpair(start=start)
    assert lam == pytest.approx(w[0], rel=2 * EIG_RTOL)
    assert counts < 250


@needs_kernel
def test_min_eigenvalue_of_degenerate_and_diagonal_chains():
    """The straight chain in zero field: H = diag(k), the smallest eigenvalue repeated (x
    and y bending alike); and the straight chain against its axis field (a known matrix)."""
    n = 20
    k = np.tile([2.0, 2.0, 40.0], (n, 1))
    m = np.tile([0.0, 0.0, 1.0 / n], (n, 1))
    ev = KernelChain(LIB)
    _, _, hess = ev.derivatives(np.zeros((n, 3)), k, m, np.zeros(3))
    assert hess.min_eigenvalue() == pytest.approx(2.0, rel=1e-12)
    _, _, hess = ev.derivatives(np.zeros((n, 3)), k, m, np.array([0.0, 0.0, -1.0]))
    w, V = np.linalg.eigh(dense(hess))
    assert hess.min_eigenvalue() == pytest.approx(w[0], rel=1e-9)
    # the lowest pair is degenerate (x and y bending): start from the third eigenvector,
    # and from one that is zero on the first joint, as a frame's warm start can be
    for start in (V[:, 2], np.concatenate((np.zeros(3), V[3:, 0]))):
        assert hess.min_eigenvalue(start=start) == pytest.approx(w[0], rel=1e-9)
    # nearly degenerate (y bending 1e-5 stiffer than x, far more than the tolerance),
    # started from the y mode: inverse iteration stays on it, the search must not
    k[:, 1] *= 1 + 1e-5
    _, _, hess = ev.derivatives(np.zeros((n, 3)), k, m, np.array([0.0, 0.0, -1.0]))
    w, V = np.linalg.eigh(dense(hess))
    assert w[1] - w[0] > 1e3 * EIG_RTOL * w[0]
    lam, _, counts = hess.min_eigenpair(start=V[:, 1])
    assert lam == pytest.approx(w[0], rel=2 * EIG_RTOL)
    assert counts < 250


def _dense_replay(monkeypatch, *args, **kwargs):
    with monkeypatch.context() as mp:
        mp.setattr(replay_module, "new_evaluator", DenseChain)
        return replay(*args, **kwargs)


LINK_M = 10e-3
# N m / rad, the test robot's order of magnitude; x and y unlike, so that a buckle has
# one direction (alike, it would pick one of two in a degenerate eigenspace by round-off)
K_LINK = np.array([3.9e-5, 4.6e-5, 1.6e-3])
M_LINK = 1.8e-3  # A m^2


@needs_kernel
@pytest.mark.parametrize("case", ["nonplanar swings", "buckling"])
def test_replay_structured_equals_dense(case, monkeypatch):
    """The same frames through both paths: equilibria within 1e-9 rad, the same flags,
    smallest eigenvalues within the stated tolerance and metrics to round-off; the
    buckling case passes saddles (indefinite Hessians, the eigenvector escape)."""
    if case == "nonplanar swings":
        n = 3
        ang = np.radians([20.0, 80.0, 140.0])
        m = M_LINK * np.column_stack([np.sin(ang), 0.3 * np.ones(n), np.cos(ang)])
        rows = [(1e-3 * i, np.array([8e-3 * math.cos(0.2 * i), 3e-3 * math.sin(0.3 * i), 6e-3 * math.sin(0.2 * i)]))
                for i in range(1, 31)]
        start = 0.0
    else:
        n = 5
        m = np.tile([0.0, 0.0, M_LINK], (n, 1))
        rows = [(n * LINK_M, np.array([0.0, 0.0, -1.3 * 6e-3 * j / 6])) for j in range(1, 7)]
        start = n * LINK_M
    design = ChainDesign(LINK_M, np.tile(K_LINK, (n, 1)), m)
    path = np.column_stack([np.zeros(n + 1), np.zeros(n + 1), LINK_M * np.arange(n + 1)])
    fast = replay(design, rows, 5, path_points_m=path, start_inserted_m=start, perturbation_rad=1e-4)
    slow = _dense_replay(monkeypatch, design, rows, 5, path_points_m=path, start_inserted_m=start,
                         perturbation_rad=1e-4)
    assert len(fast.frames) == len(slow.frames)
    for a, b in zip(fast.frames, slow.frames):
        np.testing.assert_allclose(a.joint_angles_rad, b.joint_angles_rad, rtol=0, atol=EQUILIBRIUM_ATOL_RAD)
        np.testing.assert_allclose(a.points_m, b.points_m, rtol=0, atol=1e-12)
        assert a.min_hessian_eig == pytest.approx(b.min_hessian_eig, rel=2 * EIG_RTOL, abs=1e-12)
        assert (a.stable, a.converged) == (b.stable, b.converged)
    for key, value in slow.metrics().items():
        # exact for flags and absent values (None: no lumen), to round-off for numbers
        expected = value if value is None or isinstance(value, (bool, dict)) else pytest.approx(value, rel=1e-9, abs=1e-12)
        assert fast.metrics()[key] == expected, key
    if case == "buckling":
        assert min(f.min_hessian_eig for f in fast.frames) > 0 and fast.stable_throughout
        assert np.max(np.abs(fast.frames[-1].joint_angles_rad)) > 0.1  # it did buckle


def test_without_a_compiler_the_replay_takes_the_dense_path(monkeypatch):
    monkeypatch.setattr(kernel, "_loaded", {})
    monkeypatch.setattr(kernel, "_compiler", lambda: None)
    assert kernel.load() is None
    assert isinstance(replay_module.new_evaluator(), DenseChain)
    monkeypatch.setattr(kernel, "_loaded", {})
    monkeypatch.setenv(kernel.ENV_SWITCH, "off")
    assert kernel.load() is None


@needs_kernel
def test_kernel_cache_rebuilds_a_broken_file_and_then_reuses_it(tmp_path, monkeypatch):
    monkeypatch.setenv("MCR_OPT_CACHE", str(tmp_path))
    monkeypatch.setattr(kernel, "_loaded", {})
    target = tmp_path / kernel.library_name(kernel._compiler())
    target.write_bytes(b"not a library")  # a corrupt cache file
    lib = kernel.load()
    assert lib is not None and lib.buffer_length(3) == 46  # 1 + 15 * 9
    assert target.stat().st_size > 100
    mtime = target.stat().st_mtime_ns
    monkeypatch.setattr(kernel, "_loaded", {})
    assert kernel.load() is not None
    assert target.stat().st_mtime_ns == mtime  # reused, not built again
    assert [p.name for p in tmp_path.iterdir()] == [target.name]  # no temporary left


@needs_kernel
def test_kernel_is_never_loaded_from_a_folder_others_can_write(tmp_path, monkeypatch):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    monkeypatch.setenv("MCR_OPT_CACHE", str(shared))
    monkeypatch.setattr(kernel, "_loaded", {})
    lib = kernel.load()  # from the private temporary folder instead
    assert lib is not None and not lib._name.startswith(str(shared))
    assert list(shared.iterdir()) == []
