"""The replay's compiled chain kernel (``_chain_kernel.c``), built with the system C
compiler on first use and kept in the user's cache (docs/replay.md).

:func:`load` returns the ctypes library, or None when it cannot be had (no compiler, a
failed build, a library that does not load, or ``MCR_OPT_KERNEL=off``); the replay then
takes its dense numpy/LAPACK path, slower and with the same results.

- compiler: ``$CC`` if set, else ``cc``, else ``gcc``; flags ``-O2 -std=c99 -fPIC -shared``
  (IEEE arithmetic: no fast-math, no -march, so a cached library also runs on another
  machine of the same platform);
- cache: ``$MCR_OPT_CACHE`` if set, else ``$XDG_CACHE_HOME/mcr-opt``, else
  ``~/.cache/mcr-opt`` (the folder the NLP cache uses), falling back to the system's
  temporary folder (``mcr-opt-UID``, mode 0700) where that cannot be written;
  ``MCR_OPT_CACHE=off`` uses the temporary one only. A folder is used only if it is the
  user's and nobody else can write to it. The file is named by a checksum of the source,
  the compiler, the flags and the platform, so an edited source builds anew. It is
  compiled to a temporary name in the same folder and renamed into place, so two
  processes building at once are safe; a cached file that does not load is built anew.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import sys
import tempfile
import zlib
from pathlib import Path

SOURCE = Path(__file__).with_name("_chain_kernel.c")
FLAGS = ("-O2", "-std=c99", "-fPIC", "-shared")
ENV_SWITCH = "MCR_OPT_KERNEL"  # "off": never build or load the kernel
BUILD_TIMEOUT_S = 60.0

_P = ctypes.c_void_p
_I = ctypes.c_int
_D = ctypes.c_double
_SIGNATURES = {  # name: (restype, argtypes)
    "buffer_length": (_I, (_I,)),
    "chain_energy": (_D, (_I, _P, _P, _P, _P)),
    "chain_points": (None, (_I, _P, _P, _P)),
    "chain_eval": (_I, (_I, _P, _P, _P, _P, _P)),
    "ldl_factor": (_I, (_I, _P, _P, _P, _D, _D, _P, _P)),
    "ldl_solve": (None, (_I, _P, _P, _P, _P, _P)),
    "hessian_product": (None, (_I, _P, _P, _P, _P, _P)),
    "min_eigenvalue": (_D, (_I, _P, _P, _P, _P, _P, _I, _D, _P, ctypes.POINTER(_I))),
    # the same for a generator rank R (4, or 5 with gravity), and the gravity term (n, W)
    "buffer_length_r": (_I, (_I, _I)),
    "chain_energy_r": (_D, (_I, _P, _P, _P, _P, _P, _P)),
    "chain_eval_r": (_I, (_I, _P, _P, _P, _P, _P, _P, _P)),
    "ldl_factor_r": (_I, (_I, _I, _P, _P, _P, _D, _D, _P, _P)),
    "ldl_solve_r": (None, (_I, _I, _P, _P, _P, _P, _P)),
    "hessian_product_r": (None, (_I, _I, _P, _P, _P, _P, _P)),
    "min_eigenvalue_r": (_D, (_I, _I, _P, _P, _P, _P, _P, _I, _D, _P, ctypes.POINTER(_I))),
}

_loaded: dict = {}


def _cache_folders():
    env = os.environ.get("MCR_OPT_CACHE", "").strip()
    if env.lower() != "off":
        if env:
            yield Path(env).expanduser()
        else:
            xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
            yield (Path(xdg) if xdg else Path.home() / ".cache") / "mcr-opt"
    yield Path(tempfile.gettempdir()) / f"mcr-opt-{os.getuid() if hasattr(os, 'getuid') else 'user'}"


def _private(folder: Path) -> bool:
    """Create ``folder`` (mode 0700) if needed; True if it is this user's and nobody else
    can write to it. A library is loaded only from such a folder (the temporary one is
    shared: another user must not be able to plant a library there)."""
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = folder.stat()
    return (not hasattr(os, "getuid") or st.st_uid == os.getuid()) and not st.st_mode & 0o022


def _compiler() -> str | None:
    cc = os.environ.get("CC", "").strip()
    for name in ([cc] if cc else []) + ["cc", "gcc"]:
        path = shutil.which(name)
        if path:
            return path
    return None


def library_name(compiler: str) -> str:
    """The cached library's file name: 64 bits of checksum (CRC-32 and Adler-32) of the
    source, the compiler, the flags and the platform (zlib: hashlib's import costs more
    than the whole lookup, and this names a cache file, it guards nothing)."""
    machine = os.uname().machine if hasattr(os, "uname") else ""
    data = SOURCE.read_bytes() + "\0".join((compiler, *FLAGS, sys.platform, machine, sys.implementation.name)).encode()
    return f"chain-kernel-{zlib.crc32(data):08x}{zlib.adler32(data):08x}.so"


def _build(compiler: str, target: Path) -> bool:
    import subprocess  # only here: its import costs a few ms, and the build runs once

    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=target.name + ".", suffix=".tmp", dir=target.parent)
    os.close(fd)
    try:
        try:
            done = subprocess.run([compiler, *FLAGS, "-o", tmp, str(SOURCE), "-lm"], capture_output=True,
                                  timeout=BUILD_TIMEOUT_S)
        except subprocess.SubprocessError:  # a compiler that hangs
            return False
        if done.returncode != 0:
            return False
        os.replace(tmp, target)
        return True
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _open(path: Path):
    lib = ctypes.CDLL(str(path))
    for name, (res, args) in _SIGNATURES.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib


def load():
    """The kernel library (ctypes.CDLL), or None where it cannot be built or loaded."""
    if "lib" in _loaded:
        return _loaded["lib"]
    lib = None
    if os.environ.get(ENV_SWITCH, "").strip().lower() != "off":
        try:
            compiler = _compiler()
            name = library_name(compiler) if compiler else None
            for folder in (_cache_folders() if name else ()):
                path = folder / name
                try:
                    if not _private(folder):
                        continue
                    if path.exists():
                        try:
                            lib = _open(path)
                            break
                        except (OSError, AttributeError):
                            pass  # a broken file: built anew
                    if _build(compiler, path):
                        lib = _open(path)
                        break
                except (OSError, AttributeError, ValueError):
                    continue  # an unwritable folder or a library that does not load: the next folder
        except OSError:
            lib = None
    _loaded["lib"] = lib
    return lib
