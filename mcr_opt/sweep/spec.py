"""SWEEP.toml: a base problem, the grid axes, solver overrides and the metrics to map.

```toml
name = "braid_ratio"                 # optional, default: the file's stem
problem = "../bile_duct.toml"        # base problem file, relative to this file
[grid]
ez_over_ex = [1, 5, 20]              # braid torsion ratio: Ez = ratio * Ex of the base problem
max_field_mT = [20, 30]              # per-axis coil limit; or (exactly one of the two):
# ex_kPa = [250, 500, 1000]          # bending modulus Ex = Ey (Ez = ratio * Ex)
[solver]                             # optional; override the base problem's [solver]
formulation = "residual"
starts = 4
seed = 0
robust = false                       # true: keep the base problem's [robust] (robust designs)
[score]                              # optional: judge every point under the rig's errors
monte_carlo = 50                     # Monte-Carlo draws per point (0: the scenarios only)
seed = 0
[output]                             # optional
map = ["mean_spatial_error_mm"]      # metrics drawn in heatmap.png (default: this one)
```
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import Section, check_number, read_toml
from ..design.formulations import FORMULATIONS, settle
from ..problem import MAX_FIELD_MT, MODULI_KPA, STARTS, Problem
from ..problem_reader import load_problem

# every metric is written to the CSV; these names can be mapped
METRICS = {
    "mean_spatial_error_mm": "replay mean error [mm]",
    "worst_step_error_mm": "worst design step error [mm]",
    "stable_throughout": "stable throughout (1 = yes)",
    "max_twist_deg": "max twist [deg]",
    # with [score]: the design under the base problem's declared rig errors
    "worst_declared_mm": "worst declared rig error [mm]",
    "monte_carlo_p95_mm": "Monte-Carlo p95 [mm]",
    "max_twist_any_deg": "max twist, any rig error [deg]",
}
SCORE_METRICS = ("worst_declared_mm", "monte_carlo_p95_mm", "max_twist_any_deg")
SECOND_AXES = {"max_field_mT": "field limit per axis [mT]", "ex_kPa": "bending modulus Ex [kPa]"}


@dataclass(frozen=True)
class SweepSpec:
    name: str
    file: str
    problem: Problem  # the base problem, solver overrides applied
    ez_over_ex: tuple[float, ...]
    max_field_mT: tuple[float, ...]
    maps: tuple[str, ...]
    ex_kPa: tuple[float, ...] = ()  # () : the base problem's Ex
    score: dict | None = None  # {"monte_carlo": n, "seed": s}: judge every point (robustness)

    @property
    def second_axis(self) -> str:
        """The grid's other axis: ``ex_kPa`` when it is given, else ``max_field_mT``."""
        return "ex_kPa" if self.ex_kPa else "max_field_mT"

    @property
    def second_values(self) -> tuple[float, ...]:
        return self.ex_kPa or self.max_field_mT

    def points(self) -> list[tuple[float, float, float | None]]:
        """Grid points (ratio, field, Ex in kPa or None), ratio-major, in the CSV's row order."""
        if self.ex_kPa:
            return [(r, self.max_field_mT[0], e) for r in self.ez_over_ex for e in self.ex_kPa]
        return [(r, b, None) for r in self.ez_over_ex for b in self.max_field_mT]


MAX_AXIS = 100  # values per grid axis
MAX_POINTS = 1000  # grid points: each is a whole multistart
EZ_OVER_EX = (1e-3, 1e3)  # braid torsion ratio: from torsion-free to a rigid tube


def _axis(sec: Section, name: str, *, min_value=0.0, max_value=None) -> tuple[float, ...]:
    values = sec.raw(name, required=True)
    if not isinstance(values, list) or not values:
        raise sec.error(name, "must be a non-empty list of numbers")
    if len(values) > MAX_AXIS:
        raise sec.error(name, f"at most {MAX_AXIS} values, got {len(values)}")
    out = tuple(check_number(v, sec.file, f"{sec.key(name)}[{i}]", min=min_value, min_exclusive=min_value == 0,
                             max=max_value)
                for i, v in enumerate(values))
    if len(set(out)) != len(out):
        raise sec.error(name, "values must be distinct")
    return out


def load_sweep(path) -> SweepSpec:
    """Read and validate SWEEP.toml; the base problem is read (and checked) too."""
    path = Path(path)
    top = Section(path, read_toml(path))
    name = top.string("name", path.stem)
    base = top.string("problem", required=True)
    base_path = path.parent / base
    if not base_path.is_file():
        raise top.error("problem", f"base problem file not found: {base_path}")

    grid = top.sub("grid", required=True)
    ratios = _axis(grid, "ez_over_ex", min_value=EZ_OVER_EX[0], max_value=EZ_OVER_EX[1])
    ex_values: tuple = ()
    if grid.has("ex_kPa"):
        if grid.has("max_field_mT"):
            raise grid.error("ex_kPa", "give one second axis, ex_kPa or max_field_mT, not both")
        ex_values = _axis(grid, "ex_kPa", min_value=MODULI_KPA[0], max_value=MODULI_KPA[1])
        fields = ()
    else:
        fields = _axis(grid, "max_field_mT", max_value=MAX_FIELD_MT)
    grid.finish()
    n_points = len(ratios) * len(ex_values or fields)
    if n_points > MAX_POINTS:
        raise InputError(path, "grid", f"{n_points} points; at most {MAX_POINTS}")

    ssec = top.sub("solver")
    formulation = ssec.string("formulation", None, choices=FORMULATIONS) if ssec.has("formulation") else None
    starts = int(ssec.number("starts", integer=True, min=STARTS[0], max=STARTS[1])) if ssec.has("starts") else None
    seed = int(ssec.number("seed", integer=True, min=0, max=2**32 - 1)) if ssec.has("seed") else None
    keep_robust = ssec.has("robust") and ssec.raw("robust")
    if ssec.has("robust") and not isinstance(ssec.raw("robust"), bool):
        raise ssec.error("robust", f"must be true or false, got {ssec.raw('robust')!r}")
    ssec.finish()

    score = None
    if "score" in top.table:
        csec = top.sub("score")
        score = {"monte_carlo": int(csec.number("monte_carlo", 50, integer=True, min=0, max=100000)),
                 "seed": int(csec.number("seed", 0, integer=True, min=0, max=2**32 - 1))}
        csec.finish()

    osec = top.sub("output")
    maps = osec.raw("map", ["mean_spatial_error_mm"])
    if isinstance(maps, str):
        maps = [maps]
    if not isinstance(maps, list) or not maps or not all(isinstance(m, str) for m in maps):
        raise osec.error("map", "must be a metric name or a non-empty list of them")
    for m in maps:
        if m not in METRICS:
            raise osec.error("map", f"unknown metric {m!r}; one of {', '.join(METRICS)}")
        if m in SCORE_METRICS and score is None:
            raise osec.error("map", f"{m!r} needs a [score] table (the points are not judged without one)")
    osec.finish()
    top.finish()

    problem = load_problem(base_path)
    if score is not None:
        # judged against the base problem's declared errors (or the rig's defaults)
        from ..rig_conditions import default_robust_spec

        score["robust"] = problem.robust or default_robust_spec()
    # applied here, not through load_problem's overrides: a [solver] formulation in the
    # base file would otherwise be reported as an unknown key
    changes = {"workers": 1}  # one process per point: the cluster is the parallelism
    if not keep_robust:
        changes["robust"] = None  # a study of nominal designs
    if formulation is not None and formulation != problem.formulation:
        changes["formulation"] = formulation
        changes["starts"] = FORMULATIONS[formulation].default_starts
    if starts is not None:
        changes["starts"] = starts
    if seed is not None:
        changes["seed"] = seed
    problem = settle(dataclasses.replace(problem, **changes))
    if keep_robust and (problem.robust is None or not problem.robust.declared):
        raise InputError(path, "solver.robust", f"the base problem {base_path} declares no [robust] table "
                         "(robust = true keeps a declared one)")
    for ex_kPa in ex_values or (problem.robot.moduli_Pa[0] * 1e-3,):
        for i, r in enumerate(ratios):
            if not MODULI_KPA[0] <= r * ex_kPa <= MODULI_KPA[1]:
                raise InputError(path, f"grid.ez_over_ex[{i}]", f"gives Ez = {r * ex_kPa:g} kPa (Ex {ex_kPa:g} kPa), "
                                 f"outside {MODULI_KPA[0]:g} .. {MODULI_KPA[1]:g} kPa")
    if not fields:
        fields = (problem.max_field_T * 1e3,)
    if problem.fixed_field_T is not None and not ex_values:
        worst = float(np.max(np.abs(problem.fixed_field_T))) * 1e3
        if worst > min(fields) + 1e-9:
            raise InputError(path, "grid.max_field_mT",
                             f"below the base problem's fixed field ({worst:g} mT per axis)")
    return SweepSpec(name, str(path), problem, ratios, fields, tuple(maps), ex_values, score)


def point_problem(base: Problem, ez_over_ex: float, max_field_mT: float, ex_kPa: float | None = None) -> Problem:
    """The base problem with Ez = ratio * Ex (Ex = Ey = ``ex_kPa`` when given) and the
    given per-axis field limit."""
    ex, ey, _ = base.robot.moduli_Pa
    if ex_kPa is not None:
        ex = ey = ex_kPa * 1e3
    robot = base.robot.with_moduli((ex, ey, ez_over_ex * ex))
    # a distinct ``file`` per point: multistart caches its NLP per (file, formulation)
    # within a process, and a Dask worker solves several points in turn
    tag = f"{base.file}#ez_over_ex={ez_over_ex:g}&max_field_mT={max_field_mT:g}&ex_kPa={ex * 1e-3:g}"
    return dataclasses.replace(base, robot=robot, max_field_T=max_field_mT * 1e-3, file=tag, workers=1)
