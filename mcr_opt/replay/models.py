"""The replay models ``simulate --model`` chooses from (docs/replay.md, docs/cosserat.md).

A model is one subclass of :class:`ReplayModel` registered here by its ``name``: it says
what it supports (friction, the retraction) and replays a solution's schedule into a
:class:`~mcr_opt.replay.chain.ReplayResult` whose frames carry ``points_m`` at the same
arc stations, so that every consumer (robustness, measure, the figures, the viewer) reads
either model's frames the same way.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from ..errors import InputError

REPLAY_MODELS: dict = {}
DEFAULT_MODEL = "chain"


def register_model(cls):
    """Class decorator: a replay model by its ``name``."""
    REPLAY_MODELS[cls.name] = cls
    return cls


def model_for(name: str, sol=None, friction: float = 0.0, perturbation_rad: float = 0.0) -> "ReplayModel":
    """The registered model ``name`` for solution ``sol`` (InputError naming ``--model`` otherwise)."""
    if name not in REPLAY_MODELS:
        raise InputError("--model", None, f"must be one of {', '.join(sorted(REPLAY_MODELS))}; got {name!r}")
    return REPLAY_MODELS[name](sol, friction, perturbation_rad)


class ReplayModel(ABC):
    """One way of replaying a schedule quasi-statically, set up for one solution (an
    instance holds numbers only: it goes to robustness' worker processes as it is)."""

    name = ""
    supports_friction = False
    supports_retraction = False

    def __init__(self, sol=None, friction: float = 0.0, perturbation_rad: float = 0.0):
        self.friction, self.perturbation_rad = float(friction), float(perturbation_rad)

    @classmethod
    def check(cls, sol, path, friction: float, retract) -> None:
        """Refuse what this model cannot replay (InputError naming the flag or key)."""
        if friction and not cls.supports_friction:
            raise InputError("--friction", None, f"needs a model with wall friction (--model "
                             f"{' | '.join(n for n, c in sorted(REPLAY_MODELS.items()) if c.supports_friction)}); "
                             f"the {cls.name} model's wall is frictionless")
        if retract and not cls.supports_retraction:
            raise InputError("--retract", None, f"is replayed by the chain model only, not by {cls.name}")

    @abstractmethod
    def replay(self, design, schedule, segments_per_link: int, path_points_m, condition=None, contact=None):
        """``(ReplayResult, extra)``: ``extra`` are keys added to the SIM.json's top level.
        ``design`` a :class:`~mcr_opt.replay.chain.ChainDesign` (placed: the base pose
        applied), ``condition`` the rest of the rig condition."""


@register_model
class ChainModel(ReplayModel):
    """The segmented rigid-link chain by continuation (:mod:`mcr_opt.replay.chain`)."""

    name = "chain"
    supports_retraction = True

    def replay(self, design, schedule, segments_per_link, path_points_m, condition=None, contact=None):
        from .chain import replay

        return replay(design, schedule, segments_per_link, path_points_m, perturbation_rad=self.perturbation_rad,
                      condition=condition, contact=contact), {}


@register_model
class CosseratModel(ReplayModel):
    """A PyElastica Cosserat rod pushed out of a sleeve and relaxed to rest every row
    (:mod:`mcr_opt.replay.cosserat`), with the wall's Coulomb friction."""

    name = "cosserat"
    supports_friction = True

    def __init__(self, sol=None, friction: float = 0.0, perturbation_rad: float = 0.0):
        super().__init__(sol, friction, perturbation_rad)
        self.diameter_m = None if sol is None else sol.diameter_m
        self.density = None if sol is None else sol.environment.robot_density_kg_per_m3

    @classmethod
    def check(cls, sol, path, friction, retract) -> None:
        super().check(sol, path, friction, retract)
        import importlib.util

        if importlib.util.find_spec("elastica") is None:
            raise InputError("--model", None, "cosserat needs PyElastica >= 1.0: pip install 'mcr-opt[cosserat]'")
        if sol.diameter_m is None:
            raise InputError(path, "robot.diameter_m", "is required by the Cosserat rod (its section)")

    def replay(self, design, schedule, segments_per_link, path_points_m, condition=None, contact=None):
        from .cosserat import RodDesign, replay_rod

        rod = RodDesign(design, self.diameter_m, self.density)
        result, stats = replay_rod(rod, schedule, segments_per_link, path_points_m, condition=condition,
                                   contact=contact, friction=self.friction, perturbation_rad=self.perturbation_rad)
        return result, {"friction_mu": self.friction, "rod": stats}
