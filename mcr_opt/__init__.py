"""mcr-opt: design, verify and drive braided magnetic soft continuum robots.

The library (docs/python-api.md): ``load_problem``, ``solve``, ``simulate``,
``load_solution``, ``load_simulation`` and ``InputError``; the first use of one of them
imports :mod:`mcr_opt.api` (so that ``mcr-opt``'s start-up and ``import mcr_opt`` stay
light).
"""

import os as _os
import sys as _sys

# The model works on many small dense matrices (at most a few hundred rows). On few cores
# a multithreaded BLAS spin-waits on each of them and runs up to 100x slower (measured:
# 98 s against 0.7 s for 50 eigh of 300x300 on 2 cores under load), and the multistart
# already keeps every core busy with processes. One BLAS thread, unless the user says:
# by environment before numpy loads, and through threadpoolctl if it already has (as
# under pytest, whose plugins import numpy first).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")


def limit_blas_threads(n: int = 1) -> None:
    """Cap the already loaded BLAS at ``n`` threads (no-op if threadpoolctl is missing)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - a declared dependency
        return
    threadpool_limits(limits=n, user_api="blas")


if "numpy" in _sys.modules and _os.environ.get("OPENBLAS_NUM_THREADS") == "1":
    limit_blas_threads(1)

__version__ = "0.1.0"

from .errors import InputError  # noqa: E402 - after the BLAS limits, which must precede numpy

_API = {"load_problem": "api", "solve": "api", "simulate": "api", "load_solution": "solution",
        "Solution": "solution", "Problem": "problem", "Simulation": "simulation",
        "load_simulation": "simulation"}
__all__ = ["InputError", *_API]


def __getattr__(name):
    if name in _API:
        import importlib

        return getattr(importlib.import_module(f".{_API[name]}", __name__), name)
    raise AttributeError(f"module 'mcr_opt' has no attribute {name!r}")
