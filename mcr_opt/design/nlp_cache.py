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

What goes into the key is the caller's responsibility: every input of ``build`` that can
change the Function (problem data, options, and a digest of the code that builds it,
:func:`source_digest`), and nothing that does not (seeds, starts, workers).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np

FORMAT = "mcr-opt-function-cache 1"
ENV = "MCR_OPT_CACHE"

# what the calls of this process did, for tests and benchmarks: "built" (the cache was
# empty, stale or corrupt, or is off) and "loaded"
STATS = {"built": 0, "loaded": 0}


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
