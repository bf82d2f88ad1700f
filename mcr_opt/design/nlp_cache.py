"""A disk cache for built CasADi Functions (the IPOPT solvers of the NLPs).

Building a symbolic NLP and its ``nlpsol`` (derivatives, sparsity, the Hessian of the
Lagrangian) costs far more than loading it back from CasADi's own serialization, and a
solve of the same problem shape builds the same solver every time. :func:`cached_function`
keys a Function by a hash of everything it depends on (the caller's ``key_parts``, plus the
package's and CasADi's versions) and keeps it, serialized, in one file per key:

- folder: ``$MCR_OPT_CACHE`` if set, else ``$XDG_CACHE_HOME/mcr-opt``, else
  ``~/.cache/mcr-opt``; ``MCR_OPT_CACHE=off`` disables the cache (every call builds);
- file: a one-line header (format, SHA-256 of the payload) and the payload, CasADi's
  ``Function.serialize()`` text. It is written to a temporary file in the same folder and
  renamed into place, so a reader sees a whole file or none, and two processes writing
  the same key at once are safe (the last rename wins; both wrote the same Function);
- a file that is missing, unreadable, truncated, fails its checksum or does not
  deserialize is ignored: the Function is built and the file rewritten. A folder that
  cannot be written only means nothing is kept. The cache never raises.

Solvers (:func:`cached_solver`) go one step further where a C compiler is at hand and
the NLP is small: the build also writes the NLP's functions as C (CasADi's
``generate_dependencies``), compiles them into a shared library kept beside the serialized
solver (its SHA-256 in a ``.sha256`` file next to it), and from then on the solver is made
from that library: a millisecond instead of deserializing the expression graphs, and
compiled evaluations. Only generated C up to :data:`MAX_COMPILED_SOURCE_BYTES` is compiled:
beyond it gcc takes tens of seconds per shape and IPOPT's own linear algebra, not the
evaluations, dominates the solve (docs/design.md, "Compiled solvers").
``MCR_OPT_COMPILE=off`` (or no compiler on ``$CC``/PATH) keeps the serialized path; a
library that fails to compile, load or match its checksum is a cache miss like any other.

What goes into the key is the caller's responsibility: every input of ``build`` that can
change the Function (problem data, options, and a digest of the code that builds it,
:func:`source_digest`), and nothing that does not (seeds, starts, workers).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np

FORMAT = "mcr-opt-function-cache 1"
ENV = "MCR_OPT_CACHE"

COMPILE_ENV = "MCR_OPT_COMPILE"
# -O1: the generated code is straight-line arithmetic; -O2/-O3 compile several times
# longer for little gain on it.
COMPILE_FLAGS = ("-O1", "-fPIC", "-shared")
COMPILE_TIMEOUT_S = 120.0
# The residual NLP of the bile duct is 0.33 MB of C (compiled in about 4 s); stage 1 with
# its lifted pivots 3.4 MB (14-33 s, for 10 % of its solve time): left serialized.
MAX_COMPILED_SOURCE_BYTES = 1_000_000

# what the calls of this process did, for tests and benchmarks: "built" (the cache was
# empty, stale or corrupt, or is off), "loaded" (from the cache, serialized or compiled)
# and "compiled" (a solver's library compiled)
STATS = {"built": 0, "loaded": 0, "compiled": 0}


def cache_dir() -> Path | None:
    """The cache folder, or None when ``MCR_OPT_CACHE=off``."""
    env = os.environ.get(ENV, "").strip()
    if env.lower() == "off":
        return None
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    return (Path(xdg) if xdg else Path.home() / ".cache") / "mcr-opt"


def _canonical(obj):
    """A JSON-able, exact and order-independent form of ``obj`` (floats by repr)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {"__dataclass__": type(obj).__qualname__,
                **{f.name: _canonical(getattr(obj, f.name)) for f in dataclasses.fields(obj)}}
    if isinstance(obj, dict):
        return {str(k): _canonical(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, np.ndarray):
        a = np.asarray(obj)
        return {"__array__": str(a.dtype), "shape": list(a.shape), "data": [_canonical(v) for v in a.reshape(-1).tolist()]}
    if isinstance(obj, (list, tuple)):
        return [_canonical(v) for v in obj]
    if isinstance(obj, np.generic):
        return _canonical(obj.item())
    if isinstance(obj, bool) or obj is None or isinstance(obj, (int, str)):
        return obj
    if isinstance(obj, float):
        return {"__float__": repr(obj)}  # exact, and nan/inf safe
    return {"__repr__": repr(obj)}


def key_digest(key_parts: dict) -> str:
    """SHA-256 of the canonical key: ``key_parts`` with the package and CasADi versions."""
    from .. import __version__

    full = {"mcr_opt": __version__, "casadi": ca.__version__, "parts": key_parts}
    text = json.dumps(_canonical(full), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def source_digest(*modules) -> str:
    """SHA-256 of the given modules' source files (a key part: code that builds the Function).

    A module without a readable file contributes its name only (the package version in
    every key still separates releases).
    """
    h = hashlib.sha256()
    for mod in modules:
        h.update(mod.__name__.encode())
        try:
            h.update(Path(mod.__file__).read_bytes())
        except (OSError, TypeError, AttributeError):
            pass
    return h.hexdigest()


def cache_path(key_parts: dict) -> Path | None:
    """Where the Function for ``key_parts`` is kept (None: the cache is off)."""
    folder = cache_dir()
    if folder is None:
        return None
    kind = "".join(c if c.isalnum() or c in "-_" else "_" for c in str(key_parts.get("kind", "function")))
    return folder / f"{kind}-{key_digest(key_parts)[:40]}.casadi"


def cached_function(key_parts: dict, build: Callable[[], ca.Function]) -> ca.Function:
    """``build()``, or the Function an earlier ``build()`` with the same key left on disk."""
    path = cache_path(key_parts)
    if path is not None:
        fn = _load(path)
        if fn is not None:
            STATS["loaded"] += 1
            return fn
    fn = build()
    STATS["built"] += 1
    if path is not None:
        _store(path, fn)
    return fn


def _load(path: Path) -> ca.Function | None:
    try:
        text = path.read_text(encoding="ascii")
    except (OSError, UnicodeError):
        return None
    header, sep, payload = text.partition("\n")
    parts = header.rsplit(" ", 1)
    if not sep or len(parts) != 2 or parts[0] != FORMAT:
        return None
    if hashlib.sha256(payload.encode("ascii")).hexdigest() != parts[1]:
        return None
    try:
        return ca.Function.deserialize(payload)
    except Exception:  # noqa: BLE001 - anything CasADi refuses is a cache miss
        return None


def _store(path: Path, fn: ca.Function) -> None:
    tmp = None
    try:
        payload = fn.serialize()
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile("w", encoding="ascii", dir=path.parent, prefix=f".{path.name}.",
                                         suffix=".tmp", delete=False) as f:
            tmp = f.name
            f.write(f"{FORMAT} {hashlib.sha256(payload.encode('ascii')).hexdigest()}\n")
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        tmp = None
    except Exception:  # noqa: BLE001 - a cache that cannot be written keeps nothing
        pass
    finally:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass


def compiler() -> str | None:
    """The C compiler solvers are compiled with (``$CC``, else gcc or cc on PATH), or None
    when there is none or ``MCR_OPT_COMPILE=off``."""
    if os.environ.get(COMPILE_ENV, "").strip().lower() == "off":
        return None
    for name in (os.environ.get("CC", "").strip(), "gcc", "cc"):
        found = shutil.which(name) if name else None
        if found:
            return found
    return None


def cached_solver(key_parts: dict, name: str, build_nlp: Callable[[], dict], options: dict,
                  plugin: str = "ipopt") -> ca.Function:
    """``nlpsol(name, plugin, build_nlp(), options)`` for ``key_parts``: made from the compiled
    library an earlier call left where there is one, else loaded or built like
    :func:`cached_function`; a build is compiled for the calls after it (and used from
    its library at once) where a compiler is at hand and the NLP is small enough."""
    cc = compiler()
    library = None
    if cc is not None:
        library = library_path({**key_parts, "compiler": cc, "flags": COMPILE_FLAGS, "plugin": plugin})
        solver = _solver_from_library(library, name, plugin, options)
        if solver is not None:
            STATS["loaded"] += 1
            return solver
    built = STATS["built"]
    solver = cached_function({**key_parts, "plugin": plugin},
                             lambda: ca.nlpsol(name, plugin, build_nlp(), options))
    # compiled right after a build only: a loaded solver was either too large or failed
    if library is not None and STATS["built"] > built and _compile(solver, cc, library):
        STATS["compiled"] += 1
        compiled = _solver_from_library(library, name, plugin, options)
        if compiled is not None:
            return compiled
    return solver


def library_path(key_parts: dict) -> Path | None:
    """Where the compiled library for ``key_parts`` is kept (None: the cache is off)."""
    path = cache_path(key_parts)
    return None if path is None else path.with_suffix(".so")


def _sha256_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _solver_from_library(library: Path | None, name: str, plugin: str, options: dict) -> ca.Function | None:
    if library is None:
        return None
    try:
        if _sha256_file(library) != library.with_suffix(".sha256").read_text(encoding="ascii").strip():
            return None
        return ca.nlpsol(name, plugin, str(library), options)
    except Exception:  # noqa: BLE001 - missing, unreadable or refused: a cache miss
        return None


def _compile(solver: ca.Function, cc: str, library: Path) -> bool:
    """Write the solver's NLP functions as C, compile them, and put the library and then
    its checksum in place (built in a private temporary folder, then renamed). False on
    any failure or a source beyond the size limit: the caller keeps the uncompiled solver."""
    try:
        library.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=library.parent, prefix=".compile-") as work:
            here = os.getcwd()
            os.chdir(work)  # generate_dependencies writes into the working directory
            try:
                solver.generate_dependencies("nlp.c")
            finally:
                os.chdir(here)
            source, built = Path(work) / "nlp.c", Path(work) / "nlp.so"
            if source.stat().st_size > MAX_COMPILED_SOURCE_BYTES:
                return False
            subprocess.run([cc, *COMPILE_FLAGS, str(source), "-o", str(built), "-lm"], check=True,
                           stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           timeout=COMPILE_TIMEOUT_S)
            checksum = Path(work) / "nlp.sha256"
            checksum.write_text(_sha256_file(built) + "\n", encoding="ascii")
            os.replace(built, library)  # the library first: a reader that sees the checksum sees it
            os.replace(checksum, library.with_suffix(".sha256"))
        return True
    except Exception:  # noqa: BLE001 - compiling is an optimisation; the solver works without it
        return False
