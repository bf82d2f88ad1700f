"""Robust fits of the pseudo-moduli of paper Eq. 4, ``K q / L = |m x B|``.

Physics (docs/conventions.md, docs/calibration.md). A specimen of length L, outer diameter d, braid core d_core
and remanent magnetization M carries the moment ``m = M pi (d^2 - d_core^2)/4 L``; its
stiffness is ``K = Ex Ix`` (bending, ``Ix = pi d^4/64``) or ``Ez Iz`` (twisting,
``Iz = pi d^4/32``). The field is orthogonal to the undeformed magnetization, so

- ``linear`` (the paper's Eq. 4 at small angles): ``q = c g`` with ``g = m B L / I`` and the
  compliance ``c = 1/E``;
- ``large-deflection``: the specimen is one rigid link on a joint of stiffness K/L (the
  toolkit's own rigid-link model, docs/conventions.md, with N = 1), so the magnet turns by q
  toward B and ``|m x B| = m B cos q``: ``q = c g cos q``.

The fit works in angle space: the residual of a reading is ``q_obs - q_model(c)`` in
radians, divided by a robust noise scale (so Huber's threshold 1.345 is in units of the
noise), and the compliance is written ``c = c_ref x`` with ``x`` near 1. The linear model
is linear in c; the large-deflection model is linearised about the current c
(Gauss-Newton, a few steps), each step a cvxpy Huber problem. The bootstrap re-solves the
same problem many times with an equivalent closed-form IRLS Huber (a one-parameter
weighted mean), which the tests check against cvxpy.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np
import scipy.stats

from ..errors import InputError
from ..robot import magnetized_area, second_moments
from .data import MODES, Ramps, Specimen

MODELS = ("linear", "large-deflection")
DEFAULT_MAX_ANGLE_DEG = {"linear": 10.0, "large-deflection": None}
HUBER_M = 1.345  # Huber threshold in noise units: 95 % efficiency for Gaussian noise
OUTLIER_SIGMAS = 5.0  # a reading this many noise scales off the fit is flagged a glitch
MIN_SCALE_RAD = math.radians(0.01)  # floor of the noise scale (noise-free data)
MIN_READINGS = 3


# ----------------------------------------------------------------------------- physics
def specimen_terms(spec: Specimen, mode: str) -> tuple[float, float]:
    """(I, m): the second moment for ``mode`` [m^4] and the specimen's moment [A m^2]."""
    ix, _, iz = second_moments(spec.diameter_m)
    moment = spec.magnetization_A_per_m * magnetized_area(spec.diameter_m, spec.core_diameter_m) * spec.length_m
    return (ix if mode == "bending" else iz), moment


def model_angle(a, model: str) -> np.ndarray:
    """Angle [rad] at linear angle ``a = c m B L / I``: ``a`` or the root of ``q = a cos q``."""
    a = np.asarray(a, dtype=float)
    if model == "linear":
        return a.copy()
    s, x = np.sign(a), np.abs(a)
    # q - x cos q is increasing and convex on [0, pi/2]: Newton from the right converges
    # monotonically, from min(x, pi/2) where it is >= 0.
    q = np.minimum(x, math.pi / 2)
    for _ in range(60):
        step = (q - x * np.cos(q)) / (1.0 + x * np.sin(q))
        q = q - step
        if np.all(np.abs(step) < 1e-14):
            break
    return s * q


def model_slope(a, q, model: str) -> np.ndarray:
    """dq/da at (a, q): 1, or cos q / (1 + a sin q) for the large-deflection model."""
    if model == "linear":
        return np.ones_like(np.asarray(a, dtype=float))
    return np.cos(q) / (1.0 + a * np.sin(q))


# ----------------------------------------------------------------------------- Huber
class _HuberProblem:
    """argmin_x sum huber(y - a x, HUBER_M) in cvxpy, built once per data size.

    ``y`` and ``a`` are Parameters (already in noise units, so the problem is well scaled),
    and the problem is DPP: the Gauss-Newton steps re-solve it without recompiling.
    """

    def __init__(self, n: int):
        self.y, self.a = cp.Parameter(n), cp.Parameter(n)
        self.x = cp.Variable()
        self.problem = cp.Problem(cp.Minimize(cp.sum(cp.huber(self.y - cp.multiply(self.a, self.x), HUBER_M))))

    def solve(self, y, a) -> float:
        self.y.value, self.a.value = y, a
        self.problem.solve(solver=cp.CLARABEL)
        if self.problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or self.x.value is None:
            raise RuntimeError(f"cvxpy Huber fit failed: {self.problem.status}")
        return float(self.x.value)


def _robust_scale(residual) -> float:
    mad = np.median(np.abs(residual - np.median(residual)))
    return max(1.4826 * float(mad), MIN_SCALE_RAD)


@dataclass(frozen=True)
class Estimate:
    """One Huber fit: compliance [1/Pa], noise scale [rad], residuals [rad]."""

    compliance: float
    scale_rad: float
    residual_rad: np.ndarray

    @property
    def outlier(self) -> np.ndarray:
        return np.abs(self.residual_rad) > OUTLIER_SIGMAS * self.scale_rad


def huber_fit(g, q_obs, model: str, solver: str = "cvxpy", c0: float | None = None,
              scale: float | None = None) -> Estimate:
    """Fit the compliance c in ``q = model(c g)`` robustly; ``g = m B L / I`` [Pa rad].

    ``solver`` is "cvxpy" (the reference) or "irls" (the fast equivalent, for the bootstrap).
    The noise scale is estimated (MAD of the residuals, twice) unless ``scale`` [rad] is given.
    """
    g, q_obs = np.asarray(g, float), np.asarray(q_obs, float)
    informative = g != 0
    if c0 is None:
        # a robust start: the median of the per-reading compliances
        ratio = q_obs[informative] / (g[informative] * (np.cos(np.clip(q_obs[informative], -1.4, 1.4))
                                                       if model != "linear" else 1.0))
        c0 = float(np.median(ratio))
    if not c0 > 0:
        c0 = float(np.median(np.abs(q_obs[informative] / g[informative]))) or 1e-6
    c_ref = c0  # the scale of the unknown: x = c / c_ref stays near 1
    c = c0
    problem = _HuberProblem(len(g)) if solver == "cvxpy" else None
    tol = 1e-8 if solver == "cvxpy" else 1e-9  # far below the noise; cvxpy's own accuracy
    fixed_scale = scale is not None
    if not fixed_scale:
        scale = _robust_scale(q_obs - model_angle(c * g, model))
    for round_ in range(1 if fixed_scale else 2):  # the scale is re-estimated once from the fit
        for _ in range(200):
            q0 = model_angle(c * g, model)
            jac = g * model_slope(c * g, q0, model)  # dq/dc [rad Pa]
            if solver == "cvxpy":
                # Gauss-Newton step: Huber fit of the linearised residual, in noise units
                x = problem.solve((q_obs - q0 + jac * c) / scale, jac * c_ref / scale)
                c_new = x * c_ref
            else:
                # IRLS: one weighted Gauss-Newton step with the Huber weights of the current
                # residuals; its fixed point solves the same equation sum psi(r) dq/dc = 0
                r = np.abs(q_obs - q0) / scale
                w = np.where(r <= HUBER_M, 1.0, HUBER_M / np.maximum(r, 1e-300))
                c_new = c + float(np.sum(w * jac * (q_obs - q0)) / np.sum(w * jac * jac))
            done = abs(c_new - c) <= tol * abs(c)
            c = c_new
            if done or (solver == "cvxpy" and model == "linear"):
                break
        residual = q_obs - model_angle(c * g, model)
        if round_ == 0 and not fixed_scale:
            scale = _robust_scale(residual)
    return Estimate(c, scale, residual)


# ----------------------------------------------------------------------------- group fits
@dataclass
class ModeFit:
    """The fit of one (group, mode): the modulus, its interval, fit quality, hysteresis."""

    group: str
    mode: str
    model: str
    max_angle_deg: float | None
    modulus_Pa: float
    ci95_Pa: tuple[float, float]  # the widened bootstrap interval (see _bootstrap_ci)
    percentiles_Pa: tuple[float, float]  # the plain 2.5-97.5 % bootstrap percentiles
    n_blocks: int  # (specimen, repetition) blocks behind the bootstrap
    scale_deg: float
    rms_residual_deg: float
    n_readings: int
    n_used: int
    n_outliers: int
    modulus_up_Pa: float
    modulus_down_Pa: float
    slope_up_deg_per_mT: float
    slope_down_deg_per_mT: float
    specimens: list[str]
    bootstrap: int
    # per-reading arrays (all readings of this group and mode), for the figures
    field_T: np.ndarray = field(repr=False)
    angle_rad: np.ndarray = field(repr=False)
    g: np.ndarray = field(repr=False)
    used: np.ndarray = field(repr=False)
    outlier: np.ndarray = field(repr=False)
    residual_rad: np.ndarray = field(repr=False)
    specimen: np.ndarray = field(repr=False)
    rising: np.ndarray = field(repr=False)

    @property
    def hysteresis_relative(self) -> float:
        """(slope up - slope down) / mean slope: 0 for no hysteresis."""
        up, down = self.slope_up_deg_per_mT, self.slope_down_deg_per_mT
        return float((up - down) / (0.5 * (up + down)))


@dataclass
class GroupResult:
    """One group's moduli: Ex from bending, Ey = Ex, Ez from twisting (None if no data)."""

    name: str
    bending: ModeFit | None
    twisting: ModeFit | None

    @property
    def moduli_Pa(self) -> list[float]:
        ex = self.bending.modulus_Pa if self.bending else math.nan
        ez = self.twisting.modulus_Pa if self.twisting else math.nan
        return [ex, ex, ez]

    @property
    def ci95_Pa(self) -> list[list[float]]:
        nan = [math.nan, math.nan]
        ex = list(self.bending.ci95_Pa) if self.bending else nan
        ez = list(self.twisting.ci95_Pa) if self.twisting else nan
        return [ex, list(ex), ez]

    @property
    def missing(self) -> list[str]:
        return (["Ex", "Ey"] if self.bending is None else []) + (["Ez"] if self.twisting is None else [])


def _small_field_slope(modulus_Pa, I, m, L) -> float:
    """Mean dq/dB at B = 0 over the specimens [deg/mT] (the same in both models)."""
    return float(np.mean(m * L / (modulus_Pa * I)) * 180.0 / math.pi * 1e-3)


def fit_mode(ramps: Ramps, specimens: dict[str, Specimen], group: str, mode: str, model: str,
             max_angle_deg: float | None, bootstrap: int, rng: np.random.Generator,
             solver: str = "cvxpy") -> ModeFit:
    """Fit one modulus to every reading of one group and mode (all specimens, repetitions).

    ``solver`` is for the main and up/down fits (the bootstrap always uses IRLS).
    """
    sel = np.flatnonzero((ramps.mode == mode) & np.array([specimens[s].group == group for s in ramps.specimen]))
    names = sorted(set(ramps.specimen[sel]))
    terms = {n: specimen_terms(specimens[n], mode) for n in names}
    I = np.array([terms[s][0] for s in ramps.specimen[sel]])
    m = np.array([terms[s][1] for s in ramps.specimen[sel]])
    L = np.array([specimens[s].length_m for s in ramps.specimen[sel]])
    B, q = ramps.field_T[sel], ramps.angle_rad[sel]
    g = m * B * L / I
    used = np.ones(len(sel), bool) if max_angle_deg is None else np.abs(q) <= math.radians(max_angle_deg)
    where = f"group {group}, {mode}"
    n_info = int(np.count_nonzero(used & (g != 0)))
    if n_info < MIN_READINGS:
        hint = " (raise --max-angle-deg or use --model large-deflection)" if max_angle_deg is not None else ""
        raise InputError(ramps.file, where, f"only {n_info} readings with a field under the "
                         f"{max_angle_deg}-degree cut-off; need {MIN_READINGS}{hint}")
    for n in names:
        own = used & (ramps.specimen[sel] == n)
        if np.sum(q[own] * B[own]) < 0:
            raise InputError(ramps.file, f"specimen {n}", "angles fall as the field rises: angle_deg "
                             "must take the sign of field_mT (flip the sign of the angles)")

    # cvxpy's Gauss-Newton steps start from the fast IRLS estimate: the same fixed point,
    # reached in two or three cvxpy solves instead of ten
    est = huber_fit(g[used], q[used], model, "irls")
    if solver != "irls":
        est = huber_fit(g[used], q[used], model, solver, c0=est.compliance)
    if not est.compliance > 0:
        raise InputError(ramps.file, where, "the fitted compliance is not positive: the readings "
                         "do not grow with the field")
    outlier = np.zeros(len(sel), bool)
    outlier[used] = est.outlier
    residual = q - model_angle(est.compliance * g, model)
    inlier = used & ~outlier
    rms = float(np.degrees(np.sqrt(np.mean(residual[inlier] ** 2)))) if inlier.any() else math.nan

    # hysteresis: the same fit on up-ramp and on down-ramp readings alone
    moduli_dir = []
    for direction in (True, False):
        part = used & (ramps.rising[sel] == direction)
        if np.count_nonzero(part & (g != 0)) >= MIN_READINGS:
            moduli_dir.append(1.0 / huber_fit(g[part], q[part], model, solver, c0=est.compliance).compliance)
        else:
            moduli_dir.append(math.nan)

    ci, percentiles, n_blocks = _bootstrap_ci(g, q, used, ramps.specimen[sel], ramps.repetition[sel], model, est,
                       bootstrap, rng)
    spec_I = np.array([terms[n][0] for n in names])
    spec_m = np.array([terms[n][1] for n in names])
    spec_L = np.array([specimens[n].length_m for n in names])
    return ModeFit(group=group, mode=mode, model=model, max_angle_deg=max_angle_deg,
                   modulus_Pa=1.0 / est.compliance, ci95_Pa=ci, percentiles_Pa=percentiles,
                   n_blocks=n_blocks, scale_deg=math.degrees(est.scale_rad),
                   rms_residual_deg=rms, n_readings=len(sel), n_used=int(used.sum()),
                   n_outliers=int(outlier.sum()), modulus_up_Pa=moduli_dir[0], modulus_down_Pa=moduli_dir[1],
                   slope_up_deg_per_mT=_small_field_slope(moduli_dir[0], spec_I, spec_m, spec_L),
                   slope_down_deg_per_mT=_small_field_slope(moduli_dir[1], spec_I, spec_m, spec_L),
                   specimens=names, bootstrap=bootstrap, field_T=B, angle_rad=q, g=g, used=used,
                   outlier=outlier, residual_rad=residual, specimen=ramps.specimen[sel],
                   rising=ramps.rising[sel])


def _bootstrap_ci(g, q, used, specimen, repetition, model, est: Estimate, n, rng):
    """95 % interval of E from a bootstrap over (specimen, repetition) blocks.

    Returns ``(interval, percentiles, n_blocks)``: ``percentiles`` is the plain 2.5-97.5 %
    percentile interval; ``interval`` is the same widened about the estimate by
    ``t(0.975, k-1) sqrt(k/(k-1)) / 1.96`` for k blocks (1.25 for the paper's 3 x 3), the
    small-sample correction of the expanded percentile interval (Hesterberg 2015): with
    nine blocks the plain percentiles cover the truth only ~85 % of the time.
    Each resample is refitted by IRLS from the full-data estimate, with its noise scale
    (a nuisance parameter; re-estimating it per resample changed nothing but the time).
    """
    keys = sorted({(s, r) for s, r, u in zip(specimen, repetition, used) if u})
    nan = (math.nan, math.nan)
    if n <= 0 or len(keys) < 2:
        return nan, nan, len(keys)
    block_of = {k: i for i, k in enumerate(keys)}
    members = [[] for _ in keys]
    for i, (s, r, u) in enumerate(zip(specimen, repetition, used)):
        if u:
            members[block_of[(s, r)]].append(i)
    members = [np.array(mb) for mb in members]
    moduli = []
    for _ in range(n):
        idx = np.concatenate([members[k] for k in rng.integers(0, len(keys), len(keys))])
        if not np.any(g[idx] != 0):
            continue
        c = huber_fit(g[idx], q[idx], model, "irls", c0=est.compliance, scale=est.scale_rad).compliance
        if c > 0:
            moduli.append(1.0 / c)
    if len(moduli) < 2:
        return nan, nan, len(keys)
    lo, hi = (float(v) for v in np.percentile(moduli, [2.5, 97.5]))
    k = len(keys)
    widen = float(scipy.stats.t.ppf(0.975, k - 1) * math.sqrt(k / (k - 1)) / scipy.stats.norm.ppf(0.975))
    e = 1.0 / est.compliance
    return (e - widen * (e - lo), e + widen * (hi - e)), (lo, hi), k


@dataclass
class Calibration:
    """Everything ``mcr-opt calibrate`` found: one GroupResult per group, sorted by name."""

    model: str
    max_angle_deg: float | None
    bootstrap: int
    seed: int
    groups: dict[str, GroupResult]


def calibrate(ramps: Ramps, specimens: dict[str, Specimen], model: str = "linear",
              max_angle_deg: float | None = ..., bootstrap: int = 200, seed: int = 0,
              solver: str = "cvxpy") -> Calibration:
    """Fit every (group, mode) present in the ramps. ``max_angle_deg=...`` takes the model's default."""
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}")
    if max_angle_deg is ...:
        max_angle_deg = DEFAULT_MAX_ANGLE_DEG[model]
    present = sorted({(specimens[s].group, mode) for s, mode in zip(ramps.specimen, ramps.mode)})
    groups: dict[str, GroupResult] = {}
    for group in sorted({g for g, _ in present}):
        fits = {}
        for k, mode in enumerate(MODES):
            if (group, mode) in present:
                # one reproducible stream per (group, mode), whatever else is in the file
                rng = np.random.default_rng([seed, zlib.crc32(group.encode()), k])
                fits[mode] = fit_mode(ramps, specimens, group, mode, model, max_angle_deg, bootstrap, rng,
                                      solver)
        groups[group] = GroupResult(group, fits.get("bending"), fits.get("twisting"))
    return Calibration(model, max_angle_deg, bootstrap, seed, groups)

