"""Magnetization profiles (``[magnetization] profile``): the design's magnetization variables.

Every formulation sees the magnetization through one :class:`MagnetizationProfile`: a
vector ``p`` of variables, a *linear* map ``u = D p (+ u0)`` to the per-link body-frame
directions (flattened, proximal link first), and unit-length equality constraints
``|u_i|^2 = 1`` for the designed links. The magnitude is the material's M V per link,
which the design cannot change (the elastomer is magnetized to saturation), so only the
directions are variables.

- ``free``: a 3-vector per link (p = u).
- ``planar``: (ux, uz) per link, in the body x-z plane (uy = 0).
- ``tip_driven``: only the distal link magnetized, along its axis (+z); nothing to design.
- ``fixed``: the problem's ``directions``; nothing to design.
- ``as_built``: an identified robot's moments (``solve --as-built``); nothing to design.

Being linear, the map is the same in CasADi (the NLPs) and numpy (the replay-based model),
and its Jacobian is the constant matrix ``D``. Adding a profile means adding one subclass
here and naming it in :data:`PROFILES`.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from .affine import affine


class MagnetizationProfile:
    """Base: fixed directions (no variables). Subclasses set ``D`` and ``block``."""

    name = ""
    block = 0  # variables per link (0: nothing to design)
    takes_directions = False  # the profile reads [magnetization] directions

    def __init__(self, problem):
        self.n = problem.robot.n_links
        self.n_vars = self.block * self.n
        self.fixed = self._fixed_directions(problem)
        self.D = self._selection()
        self.u0 = np.zeros(3 * self.n) if self.block else self.fixed.reshape(-1)

    @classmethod
    def checked_directions(cls, problem) -> np.ndarray | None:
        """The problem's ``[magnetization] directions`` as this profile takes them (unit
        rows, or None); a value the profile does not accept is an InputError naming the key."""
        if problem.fixed_directions is not None:
            takers = ", ".join(f'"{c.name}"' for c in PROFILES.values() if c.takes_directions)
            raise InputError(problem.file, "magnetization.directions", f"only allowed with profile = {takers}")
        return None

    @classmethod
    def required_directions(cls, problem) -> np.ndarray:
        """The problem's ``[magnetization] directions`` (a copy), which this profile needs."""
        if problem.fixed_directions is None:
            raise InputError(problem.file, "magnetization.directions", f'is required with profile = "{cls.name}"')
        return np.array(problem.fixed_directions, dtype=float)

    def _fixed_directions(self, problem) -> np.ndarray | None:
        return None

    def _selection(self) -> np.ndarray:
        """D (3N, n_vars): which body component each variable is (none for a fixed profile)."""
        return np.zeros((3 * self.n, 0))

    def directions(self, p):
        """Flattened (3N,) body-frame directions, CasADi or numpy alike (linear in p)."""
        if not self.block:
            return self.u0
        return affine(self.D, p)

    def directions_array(self, p) -> np.ndarray:
        """(N, 3) numeric directions."""
        return np.asarray(self.directions(np.asarray(p, dtype=float))).reshape(self.n, 3)

    def unit_directions(self, p) -> tuple[np.ndarray, np.ndarray]:
        """(u (N, 3), du/dp (N, 3, n_vars)): the directions normalised link by link.

        Formulations that model through the replay use these, so their objective does
        not change along p's radial directions; the unit constraints then carry zero
        multipliers and add no (indefinite) curvature to the NLP's Hessian.
        """
        v = self.directions_array(p)
        if not self.block:
            return v, np.zeros((self.n, 3, 0))
        norm = np.maximum(np.linalg.norm(v, axis=1), 1e-12)
        u = v / norm[:, None]
        D = self.D.reshape(self.n, 3, self.n_vars)
        proj = (np.eye(3)[None] - u[:, :, None] * u[:, None, :]) / norm[:, None, None]
        return u, np.einsum("nij,njk->nik", proj, D)

    def unit_residuals(self, p) -> list:
        """|u_i|^2 - 1 per designed link (to be constrained to zero)."""
        if not self.block:
            return []
        b = self.block
        return [sum(p[b * i + j] ** 2 for j in range(b)) - 1 for i in range(self.n)]

    def random_start(self, unit_sample: np.ndarray) -> np.ndarray:
        """Variables from uniform samples in [0, 1)^(2N): uniform on the sphere or circle."""
        return np.zeros(0)

    def turn_closed(self, axis: int) -> bool:
        """Whether every direction the profile allows stays allowed when turned about
        body ``axis`` (what the rotation gauge of :mod:`.gauge` needs)."""
        return False

    @property
    def sample_dim(self) -> int:
        return 2 * self.n if self.block else 0

    def from_directions(self, dirs) -> np.ndarray:
        """Variables for given (N, 3) directions, projected onto the profile and normalised."""
        if not self.block:
            return np.zeros(0)
        v = (np.asarray(dirs, dtype=float).reshape(-1) @ self.D).reshape(self.n, self.block)
        norm = np.linalg.norm(v, axis=1, keepdims=True)
        norm[norm < 1e-12] = 1.0
        return (v / norm).reshape(-1)


class Free(MagnetizationProfile):
    name, block = "free", 3

    def turn_closed(self, axis):
        return True

    def _selection(self):
        return np.eye(3 * self.n)

    def random_start(self, unit_sample):
        u = np.asarray(unit_sample).reshape(self.n, 2)
        z = 2 * u[:, 0] - 1
        phi = 2 * np.pi * u[:, 1]
        r = np.sqrt(1 - z ** 2)
        return np.column_stack([r * np.cos(phi), r * np.sin(phi), z]).reshape(-1)


class Planar(MagnetizationProfile):
    """In the body x-z plane: the plane of a planar path with the identity base frame."""

    name, block = "planar", 2

    def turn_closed(self, axis):
        return axis == 1  # the body x-z plane turns into itself about y only

    def _selection(self):
        D = np.zeros((3 * self.n, 2 * self.n))
        for i in range(self.n):
            D[3 * i, 2 * i] = 1.0  # ux
            D[3 * i + 2, 2 * i + 1] = 1.0  # uz
        return D

    def random_start(self, unit_sample):
        a = 2 * np.pi * np.asarray(unit_sample).reshape(self.n, 2)[:, 0]
        return np.column_stack([np.cos(a), np.sin(a)]).reshape(-1)


class TipDriven(MagnetizationProfile):
    """The paper's tip-driven control: only the distal link, along its axis."""

    name = "tip_driven"

    def _fixed_directions(self, problem):
        d = np.zeros((self.n, 3))
        d[-1, 2] = 1.0
        return d


class Fixed(MagnetizationProfile):
    name = "fixed"
    takes_directions = True

    @classmethod
    def checked_directions(cls, problem):
        directions = cls.required_directions(problem)
        norms = np.linalg.norm(directions, axis=1)
        nonzero = norms > 1e-12
        if not np.any(nonzero):
            raise InputError(problem.file, "magnetization.directions", "at least one link must be magnetized")
        directions[nonzero] /= norms[nonzero, None]
        return directions

    def _fixed_directions(self, problem):
        return self.checked_directions(problem)


class AsBuilt(MagnetizationProfile):
    """The identified robot's moments (``mcr-opt solve --as-built``): ``directions`` are
    each link's moment over the material's M V, kept as given (their lengths are the
    moment ratios identification found), so every formulation's ``M V u`` is the built
    moment; nothing to design."""

    name = "as_built"
    takes_directions = True
    # a moment ratio outside this is no robot built to the design (a unit slip?)
    RATIO = (0.2, 5.0)

    @classmethod
    def checked_directions(cls, problem):
        directions = cls.required_directions(problem)
        ratio = np.linalg.norm(directions, axis=1)
        if np.any(ratio < cls.RATIO[0]) or np.any(ratio > cls.RATIO[1]):
            raise InputError(problem.file, "magnetization.directions", f"as-built moment ratios must be within "
                             f"{cls.RATIO[0]:g}..{cls.RATIO[1]:g} of M V; got {np.round(ratio, 3).tolist()}")
        return directions

    def _fixed_directions(self, problem):
        return self.checked_directions(problem)


PROFILES: dict[str, type[MagnetizationProfile]] = {c.name: c for c in (Free, Planar, TipDriven, Fixed, AsBuilt)}


def profile_class(problem) -> type[MagnetizationProfile]:
    """The problem's profile class, its keys checked; an unknown name or a key the profile
    does not take is an input error naming the key."""
    try:
        cls = PROFILES[problem.profile]
    except KeyError:
        raise InputError(problem.file, "magnetization.profile",
                         f"must be one of {', '.join(PROFILES)}; got {problem.profile!r}") from None
    cls.checked_directions(problem)
    return cls


def profile_for(problem) -> MagnetizationProfile:
    """The problem's profile object (:func:`profile_class`)."""
    return profile_class(problem)(problem)
