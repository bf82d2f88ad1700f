"""Loading a problem file with everything it names: material, centerline, IPOPT options.

:mod:`mcr_opt.problem` parses and validates the text only and imports nothing above the
core. The references a problem file makes to other rooms are resolved here, one layer
up, by passing resolvers in: ``[robot] material`` by the calibration's MATERIAL.toml
reader, ``[path] centerline`` by the path planner. ``[solver] options`` are checked
against IPOPT itself (an unknown name, a wrong type, an out-of-range value), so that a
typo is refused at the door, by key, instead of failing in every worker of the
multistart. This is the entry point every command uses: :func:`load_problem`.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

from .errors import InputError
from .problem import Problem, parse_problem
from .robot import Robot


def load_problem(path, overrides: dict | None = None, *, check_solver_options: bool = True) -> Problem:
    """Read, validate and resolve a problem file (docs/file-formats.md).

    ``overrides`` as for :func:`mcr_opt.problem.parse_problem` (``formulation``,
    ``starts``, ``seed``, ``workers``, ``max_evaluations``, ``field_parametrization``).
    With ``check_solver_options`` (default) ``[solver] options`` are tried on IPOPT.
    """
    problem = parse_problem(path, overrides, resolve_material=material_moduli_kPa,
                            plan_centerline=planned_joint_angles, read_radius=centerline_radius)
    if check_solver_options and problem.ipopt_options:
        check_ipopt_options(problem.ipopt_options, problem.file, "solver.options")
    return problem


def material_moduli_kPa(material_path: Path, group: str, problem_path: Path, key: str):
    """(Ex, Ey, Ez) [kPa] of ``group`` in a calibration MATERIAL.toml (docs/calibration.md)."""
    from .calibration.material import load_material_moduli

    return load_material_moduli(material_path, group, problem_path, key)


def planned_joint_angles(csv_path: Path, robot: Robot) -> tuple[np.ndarray, dict]:
    """Joint angles (N, 3) [rad] and the planning report for a centerline CSV (min. strain energy)."""
    from .planning.planner import plan_from_csv

    result = plan_from_csv(csv_path, robot.n_links, robot.link_length_m, robot.joint_stiffness)
    return result.joint_angles_rad, result.report()


def centerline_radius(csv_path: Path, link_points_m: np.ndarray, problem_path: Path, key: str) -> np.ndarray:
    """The ``radius_mm`` column of a centerline CSV at each link point (base frame) [m]:
    the radius of the CSV point nearest to it (the CSV need not be in order)."""
    from .planning.cloud import read_centerline_columns

    table = read_centerline_columns(csv_path, ("radius_mm",))
    pts = table[:, :3] * 1e-3
    d2 = np.sum((np.asarray(link_points_m)[:, None, :] - pts[None]) ** 2, axis=2)
    return table[np.argmin(d2, axis=1), 3] * 1e-3


# ----------------------------------------------------------------------------- IPOPT
_TYPE_OF_ASSERT = {"is_int": "an integer", "is_double": "a real number", "is_string": "a string"}


def check_ipopt_options(options: dict, file, key_prefix: str = "solver.options") -> None:
    """Refuse IPOPT options that IPOPT does not know, or of the wrong type or range.

    Each option is tried alone on a one-variable NLP (building a CasADi ``nlpsol`` runs
    IPOPT's own option check; nothing is solved). IPOPT reports a bad value on stdout
    and CasADi then raises, so stdout is captured at the file-descriptor level, both to
    keep IPOPT's text off the user's terminal and to name the valid range. An integer
    option given a fractional number (CasADi would silently truncate it) is refused too.
    """
    import casadi as ca

    x = ca.SX.sym("x")
    nlp = {"x": x, "f": x**2}

    def attempt(name, value):
        opts = {"ipopt": {"print_level": 0, "sb": "yes", name: value}, "print_time": False}
        return _quietly(lambda: ca.nlpsol("mcr_opt_option_check", "ipopt", nlp, opts))

    for name, value in options.items():
        key = f"{key_prefix}.{name}"
        error, printed = attempt(name, value)
        if error is None and isinstance(value, float) and not value.is_integer():
            probe_error, _ = attempt(name, "?")  # learn the option's type from CasADi
            if probe_error is not None and "is_int()" in probe_error:
                raise InputError(file, key, f"IPOPT option {name} must be an integer, got {value!r}")
        if error is None:
            continue
        if "No such IPOPT option" in error:
            raise InputError(file, key, f"IPOPT has no option {name!r}")
        for marker, what in _TYPE_OF_ASSERT.items():
            if f"{marker}()" in error:
                raise InputError(file, key, f"IPOPT option {name} must be {what}, got {value!r}")
        detail = _ipopt_range(printed)
        raise InputError(file, key, f"{value!r} is not a valid setting for IPOPT option {name}"
                         + (f" ({detail})" if detail else ""))


def _ipopt_range(printed: str) -> str:
    """The option's type and valid range or settings from IPOPT's printed documentation."""
    m = re.search(r"### \S+ \(([^)]*)\)\s*###", printed)
    if not m:
        return ""
    kind = m.group(1)
    rng = re.search(r"^(.*<=?.*\(.*\).*<=?.*)$", printed, re.MULTILINE)
    if rng:
        return f"{kind}, {rng.group(1).strip()}"
    settings = re.findall(r"^\t(\S+) \(", printed, re.MULTILINE)
    return f"{kind}: one of {', '.join(settings)}" if settings else kind


def _quietly(build) -> tuple[str | None, str]:
    """Run ``build()`` with stdout captured: (error text or None, what was printed).

    Both levels: CasADi's Python module sends IPOPT's text to ``sys.stdout`` (which may be
    any Python object, e.g. under a test runner), and a build without that routing writes
    to file descriptor 1 directly.
    """
    sys.stdout.flush()
    python_out = io.StringIO()
    saved = os.dup(1)
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 1)
        try:
            with contextlib.redirect_stdout(python_out):
                try:
                    build()
                    error = None
                except Exception as exc:  # noqa: BLE001 - CasADi raises RuntimeError with the reason
                    error = str(exc)
        finally:
            _flush_c_stdout()  # C stdio buffers: flush into the sink, not later
            os.dup2(saved, 1)
            os.close(saved)
        sink.seek(0)
        printed = sink.read(65536).decode("utf-8", errors="replace")
    return error, python_out.getvalue() + printed


def _flush_c_stdout() -> None:
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no C library handle (not POSIX): nothing buffered to lose
        pass
