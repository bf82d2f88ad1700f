"""Identify the robot as built from measured frames (docs/as_built.md, "Identification").

A regularised, robust nonlinear least squares over the parameters of
:class:`~mcr_opt.as_built.robot_model.AsBuiltModel`: every measured point of every frame
of every run, each coordinate weighted by the tracker's noise, plus a Gaussian prior
centred on the design whose width is the fabrication tolerance (and a stray-field
prior). The loss is soft-L1 beyond ``OUTLIER_SIGMAS`` noise sigmas, so a frame that is
off by a blunder pulls like a few sigmas, not like its square. The solver is scipy's
trust-region reflective least squares with the model's exact Jacobian (implicit function
theorem through each replayed equilibrium); the covariance is the Gauss-Newton one at the
solution, inflated by the fit's reduced chi-square when the data scatter more than the
stated noise.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .robot_model import AsBuiltModel

OUTLIER_SIGMAS = 3.0
# A parameter whose posterior variance is more than this share of its prior variance is
# "held by the prior": the data barely constrain it.
PRIOR_HELD = 0.5


@dataclass(frozen=True)
class Priors:
    """Widths of the prior around the design (1-sigma)."""

    direction_deg: float = 5.0  # per link, each of the two tangent components
    moment_scale: float = 0.10  # per link, of the log moment (about a relative scale)
    stray_field_mT: float = 1.0  # per axis

    def sigmas(self, n_links: int) -> np.ndarray:
        return np.concatenate([np.full(2 * n_links, np.radians(self.direction_deg)),
                               np.full(n_links, self.moment_scale), np.full(3, self.stray_field_mT)])


@dataclass(frozen=True)
class Identification:
    """The fit: parameters, their covariance, and what the data could separate."""

    model: AsBuiltModel
    theta: np.ndarray
    covariance: np.ndarray
    fit_rms_mm: float
    n_points: int
    n_outliers: int  # measured points more than OUTLIER_SIGMAS noise sigmas off the fit
    chi2_reduced: float
    posterior_over_prior: np.ndarray  # per parameter, posterior / prior variance
    status: str
    iterations: int
    seconds: float
    stable: bool

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(np.diag(self.covariance))

    @property
    def moments_Am2(self) -> np.ndarray:
        return self.model.moments(self.theta)[0]

    @property
    def stray_field_mT(self) -> np.ndarray:
        return self.model.split(self.theta)[2]

    def direction_sigma_deg(self) -> np.ndarray:
        """Per link, the 1-sigma of its direction: the larger axis of its 2 x 2 covariance."""
        N = self.model.n_links
        out = []
        for i in range(N):
            block = self.covariance[2 * i:2 * i + 2, 2 * i:2 * i + 2]
            out.append(np.degrees(np.sqrt(max(float(np.linalg.eigvalsh(block)[-1]), 0.0))))
        return np.array(out)

    def moment_scale(self) -> tuple[np.ndarray, np.ndarray]:
        """(per link moment / designed moment, its 1-sigma)."""
        N = self.model.n_links
        rho, s = self.theta[2 * N:3 * N], self.sigma[2 * N:3 * N]
        return np.exp(rho), np.exp(rho) * s

    def held_by_prior(self) -> list[str]:
        names = self.model.names()
        return [names[i] for i in np.flatnonzero(self.posterior_over_prior > PRIOR_HELD)]


def identify(design, runs, *, noise_mm: float = 0.2, priors: Priors = Priors(), segments_per_link: int = 10,
             max_iterations: int = 50) -> Identification:
    """Fit the robot as built to every observation of ``runs`` (:class:`Run` records of the
    design ``design``, a :class:`~mcr_opt.replay.chain.ChainDesign`)."""
    from scipy.optimize import least_squares

    started = time.perf_counter()
    model = AsBuiltModel(design, segments_per_link)
    measured = [np.concatenate([o.points_mm.ravel() for o in run.observations]) for run in runs]
    y = np.concatenate(measured) if measured else np.zeros(0)
    if not len(y):
        raise ValueError("no measured points to identify from")
    prior_sigma = priors.sigmas(model.n_links)
    cache: dict = {}

    def evaluate(theta):
        key = theta.tobytes()
        if key not in cache:
            cache.clear()
            predictions = [model.predict(theta, run) for run in runs]
            pred = np.concatenate([np.concatenate([p.ravel() for p in pr.points_mm]) for pr in predictions])
            J = np.concatenate([np.concatenate([j.reshape(-1, model.n_params) for j in pr.jacobians])
                                for pr in predictions])
            cache[key] = (pred, J, all(pr.stable for pr in predictions))
        return cache[key]

    def residuals(theta):
        pred = evaluate(theta)[0]
        return np.concatenate([(pred - y) / noise_mm, theta / prior_sigma])

    def jacobian(theta):
        J = evaluate(theta)[1]
        return np.vstack([J / noise_mm, np.diag(1.0 / prior_sigma)])

    theta0 = np.zeros(model.n_params)
    # the soft-L1 loss acts on the whitened residuals: quadratic within OUTLIER_SIGMAS
    result = least_squares(residuals, theta0, jac=jacobian, method="trf", loss="soft_l1", f_scale=OUTLIER_SIGMAS,
                           x_scale=prior_sigma, max_nfev=max_iterations, xtol=1e-10, ftol=1e-10, gtol=1e-10)
    theta = result.x
    pred, J, stable = evaluate(theta)
    r = pred - y
    m = len(y)
    point_errors = np.linalg.norm(r.reshape(-1, 3), axis=1)
    chi2 = float(np.sum((r / noise_mm) ** 2))
    chi2_reduced = chi2 / max(m - model.n_params, 1)
    # Gauss-Newton covariance at the solution; the points beyond OUTLIER_SIGMAS do not
    # count as information (the loss has let them go)
    keep = np.repeat(point_errors <= OUTLIER_SIGMAS * noise_mm * np.sqrt(3.0), 3)
    data_info = (J[keep] / noise_mm).T @ (J[keep] / noise_mm)
    prior_info = np.diag(1.0 / prior_sigma**2)
    inflate = max(1.0, float(np.sum((r[keep] / noise_mm) ** 2)) / max(int(keep.sum()) - model.n_params, 1))
    covariance = np.linalg.inv(data_info / inflate + prior_info)
    return Identification(model, theta, covariance, float(np.sqrt(np.mean(point_errors**2))), m // 3,
                          int(np.sum(~keep[::3])), chi2_reduced, np.diag(covariance) * np.diag(prior_info),
                          str(result.message), int(result.nfev), time.perf_counter() - started, bool(stable))
