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


class Record:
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
