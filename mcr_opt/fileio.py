"""Reading, validating and atomically writing the files the toolkit exchanges.

Every reader raises :class:`~mcr_opt.errors.InputError` naming the file and key;
every writer goes through a temporary file in the target folder and ``os.replace``
so that no half-written output is ever left behind. Three guards every command uses:

* :func:`refuse_overwrite` -- no command writes over one of its own inputs;
* :class:`OutputFolder` -- a folder of outputs (``solve``, ``sweep``) is replaced as a
  unit, checked for writability before the long computation;
* :func:`atomic_write_json` refuses NaN and infinity (:class:`~mcr_opt.errors.OutputError`
  naming the key path), since no reader of ours, nor a strict reader of these formats, accepts them.

Readers bound what they take (:data:`MAX_INPUT_BYTES`) so that no input file can make a
command take more than a few hundred MB.
"""

from __future__ import annotations

import ctypes
import errno
import fnmatch
import json
import math
import os
import shutil
import sys
import tempfile
import tomllib
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from .errors import InputError, OutputError

# Largest input file any reader takes: real problem, centerline, ramp and coil files are
# kilobytes to a few MB; a larger one is a wrong file and would cost memory, not insight.
MAX_INPUT_BYTES = 64 * 2**20


# ----------------------------------------------------------------------------- writing
_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temp file + rename (never half-written)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; outputs get the usual mode
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def _jsonable(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def nonfinite_key(obj, prefix: str = "") -> tuple[str, float] | None:
    """(key path, value) of the first NaN or infinity in a JSON-able tree, else None.

    The key path is written as a reader would address it: ``steps[2].field_T[0]``.
    """
    if isinstance(obj, (bool, np.bool_)):
        return None
    if isinstance(obj, (float, np.floating)):
        return None if math.isfinite(obj) else (prefix or "(top level)", float(obj))
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "fc" and not np.all(np.isfinite(obj)):
            index = tuple(int(i) for i in np.argwhere(~np.isfinite(obj))[0])
            return prefix + "".join(f"[{i}]" for i in index), float(np.real(obj[index]))
        if obj.dtype.kind == "O":
            return nonfinite_key(obj.tolist(), prefix)
        return None
    if isinstance(obj, dict):
        for k, v in obj.items():
            found = nonfinite_key(v, f"{prefix}.{k}" if prefix else str(k))
            if found:
                return found
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            found = nonfinite_key(v, f"{prefix}[{i}]")
            if found:
                return found
    return None


def json_text(obj, path="<json>") -> str:
    """``obj`` as indented JSON; NaN or infinity raise :class:`OutputError` naming the key.

    JSON has no NaN (``json.dumps`` would write the non-standard ``NaN`` token, which
    strict parsers and the formats' readers refuse, docs/file-formats.md); a NaN in an output is always a
    numerical failure upstream, and is better stopped here, by name, than shipped.
    """
    found = nonfinite_key(obj)
    if found:
        raise OutputError(path, found[0], f"is {found[1]!r}; JSON outputs hold finite numbers only "
                          "(a numerical failure upstream); nothing written")
    try:
        return json.dumps(obj, indent=1, default=_jsonable, allow_nan=False) + "\n"
    except ValueError as exc:  # a NaN the walk could not see (inside an odd type)
        raise OutputError(path, None, f"{exc}; nothing written") from None


def atomic_write_json(path, obj) -> None:
    """Write ``obj`` as indented JSON (numpy arrays become lists), finite numbers only."""
    atomic_write_text(path, json_text(obj, path))


def refuse_overwrite(output, *inputs, option: str | None = None) -> None:
    """Raise :class:`InputError` (exit 2) when ``output`` is one of ``inputs``.

    Every command that reads files and writes one calls this before it computes, so a
    slip such as ``mcr-opt simulate sol.json -o sol.json`` cannot replace the file it
    reads. Same file means: same resolved path (symlinks followed), or, where both exist,
    the same inode (``os.path.samefile``: hard links, bind mounts, case-insensitive
    file systems). ``None`` entries among ``inputs`` are skipped (optional inputs).
    ``option`` names the command-line flag of the output, for the message.
    """
    out = Path(output)
    for inp in inputs:
        if inp is None:
            continue
        inp = Path(inp)
        same = _resolved(out) == _resolved(inp)
        if not same and out.exists() and inp.exists():
            try:
                same = os.path.samefile(out, inp)
            except OSError:
                same = False
        if same:
            flag = f" ({option})" if option else ""
            raise InputError(out, None, f"the output{flag} is the input file {inp}; "
                             "refusing to write over an input, choose another output path")


def _resolved(path: Path) -> str:
    try:
        return os.path.normcase(str(path.resolve()))
    except (OSError, RuntimeError):  # a symlink loop: compare as written
        return os.path.normcase(os.path.abspath(path))


# ----------------------------------------------------------------------------- folders
_STAGING_SUFFIX = ".mcr-tmp"


class OutputFolder:
    """A folder of outputs written as a unit: all of a run's files, or the previous ones.

    ``OutputFolder(path, owned=(...))`` checks at once (before the long computation)
    that the folder can be made: ``path`` is not a file, an existing folder holds only
    files this command writes (``owned``: names or glob patterns; anything else would
    be lost in the swap, or would be a mixture of two runs), and its parent is writable
    (tested by creating and removing a staging folder, since ``os.access`` is wrong for
    root and for many network file systems). Then::

        folder = OutputFolder(out, owned=("solution.json", "report.txt", "*.png"))
        ... compute ...
        with folder.staging() as tmp:      # a hidden sibling ".<name>.<pid>.<rand>.mcr-tmp"
            atomic_write_json(tmp / "solution.json", solution)
            ...
        # here the folder holds exactly the new files

    On leaving the block normally, the staging folder replaces ``path`` atomically
    (Linux ``renameat2(RENAME_EXCHANGE)``; elsewhere the old folder is renamed aside, the
    new one renamed in, then the old removed); on any exception the staging folder is
    removed and ``path`` is untouched. A staging folder left by a killed process (its pid
    no longer alive) is removed by the next OutputFolder on the same path.
    """

    def __init__(self, path, owned=("*",)):
        self.path = Path(path)
        self.owned = tuple(owned)
        if self.path.exists() and not self.path.is_dir():
            raise InputError(self.path, None, "output path exists and is not a folder")
        self._check_contents()
        self._created = self._make_parents()
        self._remove_stale()
        probe = self._new_staging()  # the writability test: what staging() will do
        os.rmdir(probe)

    # -- checks
    def _check_contents(self) -> None:
        if not self.path.is_dir():
            return
        for entry in sorted(self.path.iterdir()):
            if entry.is_dir() or not any(fnmatch.fnmatch(entry.name, pat) for pat in self.owned):
                raise InputError(self.path, None, f"holds {entry.name}, which this command does not write; "
                                 "the folder is replaced as a whole, so choose a new or empty folder")

    def _make_parents(self) -> list[Path]:
        """Create missing parents (remembered, so a failed run can remove them again)."""
        missing = []
        p = self.path.parent
        while not p.exists():
            missing.append(p)
            if p.parent == p:
                break
            p = p.parent
        if p.exists() and not p.is_dir():
            raise InputError(self.path, None, f"cannot create the folder: {p} is a file, not a folder")
        for p in reversed(missing):
            try:
                p.mkdir()
            except FileExistsError:
                pass
            except OSError as exc:
                raise InputError(self.path, None, f"cannot create folder {p}: {exc.strerror}") from None
        return missing

    def _new_staging(self) -> Path:
        try:
            return Path(tempfile.mkdtemp(prefix=f".{self.path.name}.{os.getpid()}.", suffix=_STAGING_SUFFIX,
                                         dir=self.path.parent))
        except OSError as exc:
            self._remove_created()
            raise InputError(self.path, None, f"cannot write in {self.path.parent}: {exc.strerror}") from None

    def _remove_stale(self) -> None:
        head = f".{self.path.name}."
        try:
            siblings = list(self.path.parent.iterdir())
        except OSError:
            return
        for p in siblings:
            if not (p.name.startswith(head) and p.name.endswith(_STAGING_SUFFIX) and p.is_dir()):
                continue
            try:
                pid = int(p.name[len(self.path.name) + 2:].split(".", 1)[0])
            except ValueError:
                continue
            if pid != os.getpid() and not _pid_alive(pid):
                shutil.rmtree(p, ignore_errors=True)

    def _remove_created(self) -> None:
        for p in self._created if hasattr(self, "_created") else ():
            try:
                p.rmdir()  # only if still empty
            except OSError:
                pass

    # -- writing
    def staging(self) -> "_Staging":
        """Context manager: yields the staging folder's Path; commits on success."""
        return _Staging(self)

    def _commit(self, tmp: Path) -> None:
        self._check_contents()  # the folder may have changed during the computation
        os.chmod(tmp, 0o777 & ~_UMASK)  # mkdtemp makes 0700; outputs get the usual mode
        if self.path.is_dir() and _exchange(tmp, self.path):
            shutil.rmtree(tmp, ignore_errors=True)  # tmp now holds the previous outputs
            return
        while True:
            try:
                os.rename(tmp, self.path)  # succeeds when path is absent (or an empty folder)
                break
            except OSError as exc:
                if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                    raise
            aside = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.{os.getpid()}.", suffix=_STAGING_SUFFIX,
                                          dir=self.path.parent))
            os.rmdir(aside)
            try:
                os.rename(self.path, aside)
            except FileNotFoundError:
                continue  # someone else moved it meanwhile: try again
            try:
                os.rename(tmp, self.path)
            except OSError:
                os.rename(aside, self.path)  # put the previous outputs back
                raise
            shutil.rmtree(aside, ignore_errors=True)
            break


class _Staging:
    def __init__(self, folder: OutputFolder):
        self.folder = folder
        self.tmp: Path | None = None

    def __enter__(self) -> Path:
        self.tmp = self.folder._new_staging()
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is None:
            try:
                self.folder._commit(self.tmp)
            except BaseException:
                shutil.rmtree(self.tmp, ignore_errors=True)
                raise
            return False
        shutil.rmtree(self.tmp, ignore_errors=True)
        self.folder._remove_created()
        return False


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths (Linux renameat2); False where that is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    renameat2.restype = ctypes.c_int
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOENT):
        return False  # a file system without exchange, or b vanished: use the renames
    raise OSError(err, os.strerror(err), str(b))


def atomic_savefig(fig, path, **kwargs) -> None:
    """Save a matplotlib figure atomically (PNG by the file's extension)."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format=Path(path).suffix.lstrip(".") or "png", **kwargs)
    atomic_write_bytes(path, buf.getvalue())


def toml_value(value) -> str:
    """Format a Python value (number, string, bool, nested lists) as TOML."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(round(float(value), 10))
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


# ----------------------------------------------------------------------------- reading
def read_toml(path) -> dict:
    """Parse a TOML file; missing, unreadable or malformed files raise InputError."""
    path = Path(path)
    check_input_size(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    except OSError as exc:
        raise InputError(path, None, f"cannot read: {exc.strerror}") from None
    try:
        return tomllib.loads(data.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, None, f"malformed TOML: {exc}") from None


def check_input_size(path) -> None:
    """Refuse files over MAX_INPUT_BYTES before reading them (no runaway input)."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError:
        return  # the read itself reports a missing or unreadable file
    if path.is_file() and size > MAX_INPUT_BYTES:
        raise InputError(path, None, f"is {size / 2**20:.0f} MB; inputs are limited to "
                         f"{MAX_INPUT_BYTES // 2**20} MB")


def read_text(path) -> str:
    """A UTF-8 text file's contents (a leading BOM, as spreadsheets write, is dropped);
    missing or unreadable files raise InputError."""
    path = Path(path)
    check_input_size(path)
    try:
        return path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    except IsADirectoryError:
        raise InputError(path, None, "is a directory, not a file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, None, f"cannot read: {exc}") from None


def data_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) of a CSV text, skipping blank lines and ``#`` comments."""
    return [(n, line) for n, line in enumerate(text.splitlines(), start=1)
            if line.strip() and not line.lstrip().startswith("#")]


def read_json(path, expected_format: str | None = None, max_version: int = 1) -> dict:
    """Parse a JSON file and check its ``format``/``version`` header."""
    path = Path(path)
    text = read_text(path)
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        if expected_format is not None:
            # a problem TOML (or any other file) where a JSON document belongs: say what it is not
            hint = " (it looks like TOML)" if path.suffix.lower() == ".toml" or _looks_like_toml(text) else ""
            kind = expected_format.rsplit("/", 1)[-1]
            raise InputError(path, None, f"not a {kind} file ({expected_format} JSON){hint}: "
                             f"malformed JSON: {exc}") from None
        raise InputError(path, None, f"malformed JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise InputError(path, None, "must hold a JSON object")
    if expected_format is not None:
        if obj.get("format") != expected_format:
            raise InputError(path, "format", f"must be {expected_format!r}, got {obj.get('format')!r}")
        version = obj.get("version")
        if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= max_version:
            raise InputError(path, "version", f"must be an integer 1..{max_version}, got {version!r}")
    return obj


def _looks_like_toml(text: str) -> bool:
    try:
        return bool(tomllib.loads(text))
    except tomllib.TOMLDecodeError:
        return False


class Section:
    """A validating view of one TOML table: ``sec.number("n_links", ...)``.

    Keys read through it are remembered, so :meth:`finish` can name any unknown key.
    """

    def __init__(self, file, table: dict, prefix: str = ""):
        self.file = str(file)
        self.table = table if table is not None else {}
        self.prefix = prefix
        self._seen: set[str] = set()
        if not isinstance(self.table, dict):
            raise InputError(self.file, prefix.rstrip(".") or None, "must be a table")

    def key(self, name: str) -> str:
        return f"{self.prefix}{name}"

    def error(self, name: str, message: str) -> InputError:
        return InputError(self.file, self.key(name), message)

    def has(self, name: str) -> bool:
        self._seen.add(name)
        return name in self.table

    def raw(self, name: str, default: Any = ..., required: bool = False):
        self._seen.add(name)
        if name not in self.table:
            if required or default is ...:
                raise self._missing(name)
            return default
        return self.table[name]

    def _missing(self, name: str) -> InputError:
        """A required key that is absent; a key in the table that looks like a misspelling
        of it is named as unknown, with the key it resembles."""
        import difflib

        # a typo keeps the length within a letter or two (a longer namesake such as
        # core_diameter_mm beside a missing diameter_mm is another key, not a misspelling)
        unread = [k for k in self.table if k not in self._seen and abs(len(k) - len(name)) <= 2]
        close = difflib.get_close_matches(name, unread, n=1, cutoff=0.8)
        if close:
            return self.error(close[0], f"unknown key (did you mean `{name}`?)")
        return self.error(name, "is required")

    def sub(self, name: str, required: bool = False) -> "Section":
        value = self.raw(name, default=None if not required else ..., required=required)
        if value is not None and not isinstance(value, dict):
            raise self.error(name, "must be a table")
        return Section(self.file, value or {}, f"{self.key(name)}.")

    def number(self, name, default: Any = ..., *, integer=False, min=None, max=None,
               min_exclusive=False, required=False) -> float:
        value = self.raw(name, default, required)
        return check_number(value, self.file, self.key(name), integer=integer, min=min, max=max,
                            min_exclusive=min_exclusive)

    def string(self, name, default: Any = ..., *, choices: Iterable[str] | None = None,
               required=False) -> str:
        value = self.raw(name, default, required)
        if not isinstance(value, str):
            raise self.error(name, f"must be a string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.error(name, f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    def boolean(self, name, default: Any = ..., required=False) -> bool:
        value = self.raw(name, default, required)
        if not isinstance(value, bool):
            raise self.error(name, f"must be true or false, got {value!r}")
        return value

    def array(self, name, shape, default: Any = ..., *, min=None, max=None, required=False):
        """A numeric array; ``shape`` entries of ``None`` accept any length."""
        value = self.raw(name, default, required)
        return check_array(value, self.file, self.key(name), shape, min=min, max=max)

    def finish(self) -> None:
        """Raise for the first key that nobody read (an unknown key)."""
        import difflib

        for name in self.table:
            if name not in self._seen:
                close = difflib.get_close_matches(name, sorted(self._seen), n=1, cutoff=0.8)
                raise self.error(name, "unknown key" + (f" (did you mean `{close[0]}`?)" if close else ""))


def check_number(value, file, key, *, integer=False, min=None, max=None, min_exclusive=False):
    """Check one finite number within bounds; returns it as int or float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(file, key, f"must be a number, got {value!r}")
    if integer and not (isinstance(value, int) or float(value).is_integer()):
        raise InputError(file, key, f"must be an integer, got {value!r}")
    if not math.isfinite(value):
        raise InputError(file, key, f"must be finite, got {value!r}")
    if min is not None and (value <= min if min_exclusive else value < min):
        raise InputError(file, key, f"must be {'>' if min_exclusive else '>='} {min}, got {value!r}")
    if max is not None and value > max:
        raise InputError(file, key, f"must be <= {max}, got {value!r}")
    return int(value) if integer else float(value)


def check_array(value, file, key, shape, *, min=None, max=None) -> np.ndarray:
    """Check a (nested) list of finite numbers of the given shape (None = any length)."""
    try:
        if isinstance(value, (str, bytes, dict)) or value is None:
            raise ValueError
        arr = np.array(value, dtype=float)
    except (ValueError, TypeError):
        raise InputError(file, key, f"must be a numeric array of shape {_shape_text(shape)}") from None
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise InputError(file, key, f"must have shape {_shape_text(shape)}, got {_shape_text(arr.shape)}")
    if _has_bool(value):
        raise InputError(file, key, "must hold numbers, not booleans")
    if not np.all(np.isfinite(arr)):
        raise InputError(file, key, "must hold finite numbers only")
    if min is not None and np.any(arr < min):
        raise InputError(file, key, f"values must be >= {min}")
    if max is not None and np.any(arr > max):
        raise InputError(file, key, f"values must be <= {max}")
    return arr


def _has_bool(value) -> bool:
    if isinstance(value, bool):
        return True
    if isinstance(value, (list, tuple)):
        return any(_has_bool(v) for v in value)
    return False


def _shape_text(shape) -> str:
    return "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
