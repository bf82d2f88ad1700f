"""The chain Hessian as a semiseparable matrix: O(n) factorisation, solve and smallest
eigenvalue, through the compiled kernel of :mod:`mcr_opt.replay.kernel` (docs/replay.md).

The lower triangle of the chain Hessian (:func:`mcr_opt.model.energy_derivatives`) is
``H_ef = a_e . b_f`` for f < e, with 4-vectors a_e and b_f per elementary joint, and
``H_ee = k_e + a_e . b_e``: a rank-4 generator form. Its LDL^T factor has the same form
(``L_ef = a_e . c_f``), and the pivots follow from a 4x4 recursion over the joints from
the base, so one factorisation, one solve and one inertia count (the number of negative
pivots of H - mu I, which by Sylvester's law of inertia is the number of eigenvalues
below mu) each cost O(n), and the dense Hessian is never formed.

:class:`KernelChain` evaluates the chain (energy, gradient, generators and the factor at
zero shift, in one call); :class:`StructuredHessian` holds one evaluation's Hessian.
With gravity (``gravity = (n, w)`` of :mod:`mcr_opt.model`) the generators have rank 5
instead of 4, and everything else is the same O(n) recursion over 5 components.
"""

from __future__ import annotations

import ctypes

import numpy as np

EIG_RTOL = 1e-10  # relative tolerance of the smallest eigenvalue (or 8 eps |H|_F, if larger)


def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data


class StructuredHessian:
    """One Hessian: generators a, b (ne, R), diagonal d (ne), and the LDL^T factor of H
    (c (ne, R), pivots D (ne)), all views of one buffer the kernel wrote; R = 4, or 5 with
    gravity."""

    __slots__ = ("_lib", "ne", "buf", "non_positive_pivots", "_addr", "rank")

    def __init__(self, lib, ne: int, buf: np.ndarray, non_positive_pivots: int, address: int | None = None,
                 rank: int = 4):
        self._lib, self.ne, self.buf, self.non_positive_pivots = lib, ne, buf, non_positive_pivots
        self.rank = R = rank
        base = _ptr(buf) if address is None else address
        # addresses of a, b, d, c, D in the buffer (layout of _chain_kernel.c)
        self._addr = (base + 8 * (1 + ne), base + 8 * (1 + (1 + R) * ne), base + 8 * (1 + (1 + 2 * R) * ne),
                      base + 8 * (1 + (2 + 2 * R) * ne), base + 8 * (1 + (2 + 3 * R) * ne))

    # views into the buffer (layout of _chain_kernel.c)
    @property
    def a(self) -> np.ndarray:
        return self.buf[1 + self.ne:1 + (1 + self.rank) * self.ne].reshape(-1, self.rank)

    @property
    def b(self) -> np.ndarray:
        R = self.rank
        return self.buf[1 + (1 + R) * self.ne:1 + (1 + 2 * R) * self.ne].reshape(-1, R)

    @property
    def d(self) -> np.ndarray:
        R = self.rank
        return self.buf[1 + (1 + 2 * R) * self.ne:1 + (2 + 2 * R) * self.ne]

    @property
    def pivots(self) -> np.ndarray:
        R = self.rank
        return self.buf[1 + (2 + 3 * R) * self.ne:1 + (3 + 3 * R) * self.ne]

    @property
    def positive_definite(self) -> bool:
        return self.non_positive_pivots == 0

    def _vector(self, v) -> np.ndarray:
        v = np.ascontiguousarray(v, dtype=float)
        if v.size != self.ne:  # the kernel trusts sizes
            raise ValueError(f"a vector of {v.size} for a Hessian of {self.ne}")
        return v

    def solve(self, g: np.ndarray) -> np.ndarray:
        """x with H x = g (H positive definite; otherwise the LDL^T solve of whatever the
        factor is, which the replay never asks for)."""
        ne = self.ne
        g = self._vector(g)
        x = np.empty(ne)
        a, _, _, c, D = self._addr
        self._lib.ldl_solve_r(ne, self.rank, a, c, D, _ptr(g), _ptr(x))
        return x

    def product(self, x: np.ndarray) -> np.ndarray:
        """H x in O(n)."""
        x = self._vector(x)
        y = np.empty(self.ne)
        a, b, d, _, _ = self._addr
        self._lib.hessian_product_r(self.ne, self.rank, a, b, d, _ptr(x), _ptr(y))
        return y

    def inertia(self, mu: float) -> tuple[int, np.ndarray]:
        """(number of eigenvalues of H at or below mu, the pivots of H - mu I)."""
        ne = self.ne
        c, D = np.empty(self.rank * ne), np.empty(ne)
        a, b, d, _, _ = self._addr
        neg = self._lib.ldl_factor_r(ne, self.rank, a, b, d, float(mu), np.finfo(float).tiny, _ptr(c), _ptr(D))
        return int(neg), D

    def min_eigenvalue(self, rtol: float = EIG_RTOL, start: np.ndarray | None = None) -> float:
        """The smallest eigenvalue, to max(rtol |lambda|, 8 eps |H|_F): inverse iteration
        with a rising shift, each Rayleigh quotient certified by one inertia count, else
        bisection on the counts (``min_eigenvalue`` in _chain_kernel.c). ``start``: a
        guess of its eigenvector (e.g. the last frame's), which saves iterations only."""
        return self.min_eigenpair(rtol, start)[0]

    def min_eigenpair(self, rtol: float = EIG_RTOL, start: np.ndarray | None = None):
        """(:meth:`min_eigenvalue`, the last iterate (its eigenvector, roughly), the number
        of O(n) factorisations it took)."""
        ne = self.ne
        work = np.empty((4 + 2 * self.rank) * ne)
        work[:ne] = 1.0 if start is None else self._vector(start)
        counts = ctypes.c_int(0)
        lam = self._lib.min_eigenvalue_r(ne, self.rank, *self._addr, int(self.positive_definite), float(rtol),
                                       _ptr(work), ctypes.byref(counts))
        return float(lam), work[:ne], counts.value

    def dense_lower(self) -> np.ndarray:
        """The Hessian with its lower triangle filled (the upper holds a_f . b_e for
        f < e, which is not it): what LAPACK's and numpy's lower-triangle routines read."""
        H = self.a @ self.b.T
        H.flat[::self.ne + 1] = self.d
        return H


class KernelChain:
    """The chain's energy and derivatives through the compiled kernel (O(n) each)."""

    name = "structured"

    def __init__(self, lib):
        self._lib = lib
        self._last = {}  # input slot: (the array, its address), for arrays used as they are

    def _address(self, slot: str, a) -> tuple[np.ndarray, int]:
        """(a as a C-contiguous float array, its address). The replay passes the same k, m
        and field arrays for a whole settle; an array that needed no conversion is the
        memory the kernel reads, so its address is kept and reused while it is passed
        again (a changed value in it is still seen)."""
        last = self._last.get(slot)
        if last is not None and a is last[0]:
            return last
        c = np.ascontiguousarray(a, dtype=float)
        out = (c, _ptr(c))
        if c is a:
            self._last[slot] = out
        return out

    def _inputs(self, q, k, m, B):
        """(q, k, m, B as the arrays the kernel reads, their addresses): the caller holds
        the arrays until the kernel returns (a converted copy must outlive the call)."""
        q = np.ascontiguousarray(q, dtype=float)
        (k, kp), (m, mp), (B, Bp) = self._address("k", k), self._address("m", m), self._address("B", B)
        if not (k.size == m.size == q.size and q.size % 3 == 0 and B.size == 3):  # the kernel trusts sizes
            raise ValueError(f"chain sizes: q {q.shape}, k {k.shape}, m {m.shape}, B {B.shape}")
        return (q, k, m, B), (_ptr(q), kp, mp, Bp)

    def _gravity(self, gravity, size: int):
        """(held arrays, (n, w) addresses) of the gravity term, or (None, None)."""
        if gravity is None:
            return None, None
        (n_body, nb), (w, wp) = self._address("n", gravity[0]), self._address("w", gravity[1])
        if not (n_body.size == size and w.size == 3):  # the kernel trusts sizes
            raise ValueError(f"gravity sizes: n {n_body.shape}, w {w.shape} for {size} joints")
        return (n_body, w), (nb, wp)

    def derivatives(self, q, k, m, B, gravity=None):
        """(U, gradient, :class:`StructuredHessian`) at joint angles q (n, 3); ``gravity``
        (n_body, w) as in :mod:`mcr_opt.model` (rank-5 generators) or None."""
        arrays, pointers = self._inputs(q, k, m, B)
        n = arrays[0].size // 3
        ne = 3 * n
        if gravity is None:
            buf = np.empty(1 + 15 * ne)
            address = _ptr(buf)
            neg = self._lib.chain_eval(n, *pointers, address)
            rank = 4
        else:
            held, (nb, wp) = self._gravity(gravity, ne)
            buf = np.empty(1 + 18 * ne)
            address = _ptr(buf)
            neg = self._lib.chain_eval_r(n, *pointers, nb, wp, address)
            rank = 5
        if neg < 0:
            raise MemoryError("chain kernel: out of memory")
        return float(buf[0]), buf[1:1 + ne], StructuredHessian(self._lib, ne, buf, neg, address, rank)

    def gradient(self, q, k, m, B, gravity=None):
        """(U, gradient): one evaluation (the Hessian and its factor cost O(n) more)."""
        U, g, _ = self.derivatives(q, k, m, B, gravity)
        return U, g

    def energy(self, q, k, m, B, gravity=None) -> float:
        arrays, pointers = self._inputs(q, k, m, B)
        if gravity is None:
            return float(self._lib.chain_energy(arrays[0].size // 3, *pointers))
        held, (nb, wp) = self._gravity(gravity, arrays[0].size)
        return float(self._lib.chain_energy_r(arrays[0].size // 3, *pointers, nb, wp))

    def points(self, q, lengths) -> np.ndarray:
        """Origin and link ends (n + 1, 3), base frame."""
        q = np.ascontiguousarray(q, dtype=float)
        lengths = np.ascontiguousarray(np.broadcast_to(np.asarray(lengths, dtype=float), (q.size // 3,)))
        pts = np.empty((q.size // 3 + 1, 3))
        self._lib.chain_points(q.size // 3, _ptr(q), _ptr(lengths), _ptr(pts))
        return pts
