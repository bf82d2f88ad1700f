"""Frozen records with a checked ``replace``: one section of a problem or solution.

A record is a frozen dataclass whose values are checked where they are made. ``replace``
takes the dataclass' own (SI) field names or the lab-unit names of the TOML key (for
example ``moduli_kPa`` for ``moduli_Pa``: the ``LAB_UNITS`` table maps one to the other),
and runs the record's :meth:`check`, so that an object made in code is refused by key
exactly as the same value in a file would be (``mcr_opt.InputError``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .errors import InputError

IN_CODE = "<in code>"  # the "file" an InputError names for a value set by replace()


class FrozenDict(dict):
    """A dict that refuses every change (it still pickles, and JSON writes it as an object)."""

    def _refuse(self, *args, **kwargs):
        raise TypeError("a record's mapping is read-only: make a new record with replace()")

    __setitem__ = __delitem__ = __ior__ = clear = pop = popitem = setdefault = update = _refuse

    def __reduce__(self):
        return (FrozenDict, (dict(self),))


class FrozenList(list):
    """A list that refuses every change (equal to the list it holds; it pickles, and JSON
    writes it as an array)."""

    def _refuse(self, *args, **kwargs):
        raise TypeError("a record's list is read-only: make a new record with replace()")

    __setitem__ = __delitem__ = __iadd__ = __imul__ = append = extend = insert = pop = remove = clear = _refuse
    sort = reverse = _refuse

    def __reduce__(self):
        return (FrozenList, (list(self),))


def frozen(value):
    """A read-only view of ``value``: arrays copied with ``writeable = False``, lists as
    :class:`FrozenList`, tuples as tuples, dicts as :class:`FrozenDict`, recursively;
    anything else as it is."""
    if isinstance(value, np.ndarray):
        base = value.base
        if not value.flags.writeable and isinstance(base, np.ndarray) and not base.flags.writeable \
                and base.base is None:
            return value
        # a read-only view of a read-only copy: setting ``flags.writeable`` back fails
        owner = np.array(value, copy=True)
        owner.flags.writeable = False
        out = owner.view()
        out.flags.writeable = False
        return out
    if isinstance(value, list):  # (a FrozenList too: its items may have been unpickled writable)
        return FrozenList(frozen(v) for v in value)
    if isinstance(value, tuple) and not hasattr(value, "_fields"):
        return tuple(frozen(v) for v in value)
    if isinstance(value, dict):
        return FrozenDict({k: frozen(v) for k, v in value.items()})
    return value


def thawed(value):
    """A plain, writable copy of a :func:`frozen` value (dicts, lists and floats, as JSON
    writes them)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)) and not hasattr(value, "_fields"):
        return [thawed(v) for v in value]
    if isinstance(value, dict):
        return {k: thawed(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    return value


class FrozenFields:
    """Mixin for frozen dataclasses whose arrays, lists and dicts must not change in
    place either: every field is stored as its :func:`frozen` view, so a record is what
    it says after construction."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, frozen(getattr(self, f.name)))

    def __setstate__(self, state):
        # pickle and copy.deepcopy restore the fields without __init__: frozen again here
        for name, value in state.items():
            object.__setattr__(self, name, frozen(value))


class Record(FrozenFields):
    """Mixin for frozen dataclasses: ``replace(**changes)`` checked by :meth:`check`."""

    # lab-unit name -> (field name, factor to SI); e.g. {"moduli_kPa": ("moduli_Pa", 1e3)}
    LAB_UNITS: dict = {}
    SECTION = ""  # the section's key in a problem file, for the keys an error names

    def replace(self, **changes):
        """A copy with ``changes`` (field names, or the lab-unit names of LAB_UNITS), checked."""
        fields = {f.name for f in dataclasses.fields(self)}
        si = {}
        for name, value in changes.items():
            if name in self.LAB_UNITS:
                field, factor = self.LAB_UNITS[name]
                si[field] = _scaled(value, factor, name, self.SECTION)
            elif name in fields:
                si[name] = value
            else:
                known = sorted(fields | set(self.LAB_UNITS))
                raise InputError(IN_CODE, _key(self.SECTION, name),
                                 f"unknown key; {type(self).__name__} has {', '.join(known)}")
        new = dataclasses.replace(self, **si)
        checked = new.check(IN_CODE, f"{self.SECTION}." if self.SECTION else "")
        return new if checked is None else checked

    def check(self, file, prefix: str = ""):
        """Raise InputError for a value out of range (the keys named with ``prefix``); may
        return the record with its values normalised (arrays for lists, say)."""


def _key(section: str, name: str) -> str:
    return f"{section}.{name}" if section else name


def _scaled(value, factor: float, name: str, section: str):
    try:
        arr = np.asarray(value, dtype=float) * factor
    except (TypeError, ValueError):
        raise InputError(IN_CODE, _key(section, name), f"must be a number or numbers, got {value!r}") from None
    return float(arr) if arr.ndim == 0 else tuple(float(x) for x in arr.ravel())
