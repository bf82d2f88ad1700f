"""``ASBUILT.toml``: the robot as built, as ``mcr-opt identify`` writes it and ``solve
--as-built`` reads it (docs/as_built.md, "ASBUILT.toml").

Moments are body-frame A m^2 per link (docs/conventions.md); ``moment_scale`` is each
link's moment over its designed one (at the design's stiffness: the gauge), with its
1-sigma; the covariance of the identified parameters travels with the file so that a
design for this robot can be made robust to what is still uncertain.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import Section, atomic_write_text, check_array, read_toml, toml_value
from ..record import FrozenFields, thawed

FORMAT = "mcr-opt/as-built"
VERSION = 1
GAUGE = ("moment and stiffness enter the equilibrium only as their ratio, and a coil gain common to all "
         "axes only as its product with the moments: stiffness_scale is fixed at 1 and magnetization_Am2 "
         "holds each link's moment at the design's stiffness and coil gain")


@dataclass(frozen=True)
class AsBuilt(FrozenFields):
    """An identified robot: moments, their uncertainty, the stray field, and the fit."""

    solution: str
    magnetization_Am2: np.ndarray  # (N, 3) body frame
    magnetization_sigma_deg: np.ndarray  # (N,)
    moment_scale: np.ndarray  # (N,) moment / designed moment
    moment_scale_sigma: np.ndarray  # (N,)
    stray_field_mT: np.ndarray  # (3,)
    stray_field_sigma_mT: np.ndarray  # (3,)
    fit_rms_mm: float
    stiffness_scale: float = 1.0
    parameters: tuple = ()  # names of the covariance's rows
    covariance: np.ndarray | None = None  # of the parameters (robot_model's theta)
    identifiable: dict = field(default_factory=dict)
    fit: dict = field(default_factory=dict)  # points, outliers, logs, noise, time
    file: str = ""

    @property
    def n_links(self) -> int:
        return len(self.magnetization_Am2)

    def to_toml(self) -> str:
        lines = [f"format = {toml_value(FORMAT)}", f"version = {VERSION}", "", "[as_built]"]
        for key in ("solution", "magnetization_Am2", "magnetization_sigma_deg", "moment_scale", "moment_scale_sigma",
                    "stiffness_scale"):
            lines.append(f"{key} = {toml_value(thawed(getattr(self, key)))}")
        lines.append("stiffness_scale_sigma = 0.0  # fixed by the gauge: see [as_built.identifiable]")
        for key in ("stray_field_mT", "stray_field_sigma_mT", "fit_rms_mm"):
            lines.append(f"{key} = {toml_value(thawed(getattr(self, key)))}")
        lines += ["", "[as_built.identifiable]"]
        lines += [f"{k} = {toml_value(thawed(v))}" for k, v in self.identifiable.items()]
        lines += ["", "[as_built.fit]"]
        lines += [f"{k} = {toml_value(thawed(v))}" for k, v in self.fit.items()]
        if self.covariance is not None:
            lines += ["", "[as_built.covariance]", f"parameters = {toml_value(list(self.parameters))}",
                      f"matrix = {toml_value(np.asarray(self.covariance).tolist())}"]
        return "\n".join(lines) + "\n"

    def save(self, path) -> None:
        atomic_write_text(path, self.to_toml())


def load_as_built(path, n_links: int | None = None) -> AsBuilt:
    """Read an ASBUILT.toml; InputError naming the key for anything missing or wrong,
    including a link count other than ``n_links``."""
    path = Path(path)
    top = Section(path, read_toml(path))
    fmt = top.string("format", required=True)
    if fmt != FORMAT:
        raise InputError(path, "format", f"must be {FORMAT!r}, got {fmt!r}: not an as-built file")
    version = int(top.number("version", required=True, integer=True, min=1))
    if version > VERSION:
        raise InputError(path, "version", f"is {version}; this mcr-opt reads up to {VERSION}")
    sec = top.sub("as_built", required=True)
    raw = sec.raw("magnetization_Am2")
    if raw is None:
        raise InputError(path, "as_built.magnetization_Am2", "is required")
    moments = check_array(raw, path, "as_built.magnetization_Am2", (None, 3))
    n = len(moments)
    if n_links is not None and n != n_links:
        raise InputError(path, "as_built.magnetization_Am2", f"has {n} links; the problem's robot has {n_links}")
    if n == 0 or np.any(np.linalg.norm(moments, axis=1) <= 0):
        raise InputError(path, "as_built.magnetization_Am2", "needs a nonzero moment for every link")

    def vector(key, shape, default=None, min_value=None):
        value = sec.raw(key, default)
        if value is None:
            raise InputError(path, f"as_built.{key}", "is required")
        return check_array(value, path, f"as_built.{key}", shape, min=min_value)

    out = AsBuilt(
        solution=sec.string("solution", ""), magnetization_Am2=moments,
        magnetization_sigma_deg=vector("magnetization_sigma_deg", (n,), [0.0] * n, 0.0),
        moment_scale=vector("moment_scale", (n,), [1.0] * n, 0.0),
        moment_scale_sigma=vector("moment_scale_sigma", (n,), [0.0] * n, 0.0),
        stray_field_mT=vector("stray_field_mT", (3,), [0.0, 0.0, 0.0]),
        stray_field_sigma_mT=vector("stray_field_sigma_mT", (3,), [0.0, 0.0, 0.0], 0.0),
        fit_rms_mm=float(sec.number("fit_rms_mm", 0.0, min=0)),
        stiffness_scale=float(sec.number("stiffness_scale", 1.0, min=0, min_exclusive=True)),
        file=str(path))
    sec.number("stiffness_scale_sigma", 0.0, min=0)  # (the gauge's: read, and zero as written)
    identifiable = sec.raw("identifiable", {})
    fit = sec.raw("fit", {})
    for key, value in (("identifiable", identifiable), ("fit", fit)):
        if not isinstance(value, dict):
            raise InputError(path, f"as_built.{key}", "must be a table")
    cov = sec.raw("covariance", None)
    parameters, matrix = (), None
    if cov is not None:
        if not isinstance(cov, dict) or "parameters" not in cov or "matrix" not in cov:
            raise InputError(path, "as_built.covariance", "must be a table with parameters and matrix")
        if not isinstance(cov["parameters"], list) or len(cov["parameters"]) != 3 * n + 3:
            raise InputError(path, "as_built.covariance.parameters", f"must name the {3 * n + 3} identified "
                             "parameters (per link two direction angles and a log moment, and the stray field)")
        parameters = tuple(str(p) for p in cov["parameters"])
        matrix = check_array(cov["matrix"], path, "as_built.covariance.matrix", (len(parameters), len(parameters)))
        if not np.allclose(matrix, matrix.T, rtol=1e-6, atol=1e-15) or np.min(np.linalg.eigvalsh(matrix)) < -1e-12:
            raise InputError(path, "as_built.covariance.matrix", "must be a symmetric positive semidefinite matrix")
    sec.finish()
    top.finish()
    from dataclasses import replace

    return replace(out, identifiable=dict(identifiable), fit=dict(fit), parameters=parameters, covariance=matrix)


def as_built_of(result, solution, runs, args, priors) -> AsBuilt:
    """The :class:`AsBuilt` record of an :class:`~mcr_opt.as_built.identify.Identification`."""
    scale, scale_sigma = result.moment_scale()
    N = result.model.n_links
    held = result.held_by_prior()
    identifiable = {
        "gauge": GAUGE,
        "separated": "each link's moment direction (2 angles) and its moment/stiffness ratio, and the stray field",
        "not_fitted": "the insertion point and direction (taken as designed), gravity (not modelled)",
        "held_by_prior": held,
        "posterior_over_prior_variance": [float(x) for x in result.posterior_over_prior],
    }
    fit = {"points": result.n_points, "outliers": result.n_outliers, "chi2_reduced": result.chi2_reduced,
           "noise_mm": float(args.noise_mm), "prior_direction_deg": priors.direction_deg,
           "prior_moment_scale": priors.moment_scale, "prior_stray_field_mT": priors.stray_field_mT,
           "logs": [str(p) for p in args.logs], "runs": len(runs),
           "frames_dropped": int(sum(len(r.dropped) for r in runs)), "status": result.status,
           "evaluations": result.iterations, "seconds": round(result.seconds, 3), "stable": result.stable}
    return AsBuilt(str(args.solution), result.moments_Am2, result.direction_sigma_deg(), scale, scale_sigma,
                   result.stray_field_mT, result.sigma[3 * N:3 * N + 3], result.fit_rms_mm, 1.0,
                   tuple(result.model.names()), result.covariance, identifiable, fit)
