"""The teslameter cross-check: the field measured at a known point of the workspace
against the coil model's prediction, every row (docs/rig.md, "Teslameter").

:class:`Teslameter` is the kind of instrument (protocols ``lakeshore-f71``,
``lakeshore-475`` in :mod:`mcr_opt.rig.drivers`); :class:`FieldCheck` is the check the
runner makes with it: predicted ``B = mT_per_A @ I + offset_mT`` from the currents the
supplies read back (or, without ``[coil.electrics]``, were sent), measured from the probe; a difference beyond ``tolerance_mT`` on
any measured axis in two rows in a row is a fault (the run stops, coils to zero).
"""

from __future__ import annotations

import math
from abc import abstractmethod

import numpy as np

from .protocols import Instrument, add_kind
from .transport import BadReply, RigFault


class Teslameter(Instrument):
    """A field probe: ``start`` once before any current flows, ``read_mT`` each row."""

    @abstractmethod
    def start(self) -> str:
        """Identify and set the units; return the identity."""

    @abstractmethod
    def read_mT(self) -> np.ndarray:
        """The field (x, y, z) in mT in the coil frame; NaN on an axis it does not measure."""


TESLAMETER_PROTOCOLS: dict[str, type[Teslameter]] = {}
add_kind(Teslameter, TESLAMETER_PROTOCOLS)


def reply_numbers(link_name: str, command: str, reply: str, count: int) -> list[float]:
    """``count`` finite comma-separated numbers, or BadReply naming the command."""
    parts = reply.strip().split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise BadReply(f"{link_name}: {command} answered {reply[:80]!r}, expected {count} number(s)")
    return values


class FieldCheck:
    """Each row: the teslameter's reading against the coil model at the read-back currents."""

    def __init__(self, meter: Teslameter, coil, tolerance_mT: float, position_mm, rows_allowed: int = 2):
        self.meter = meter
        self.coil = coil
        self.tolerance_mT = float(tolerance_mT)
        self.position_mm = [float(v) for v in position_mm]
        self.rows_allowed = rows_allowed
        self.off_rows = 0

    def check(self, currents_A) -> dict:
        """Read, compare, and return the log entry; raise RigFault on the second row in a
        row beyond the tolerance."""
        measured = np.asarray(self.meter.read_mT(), dtype=float)
        predicted = self.coil.field_mT(currents_A)
        diff = measured - predicted
        seen = np.isfinite(measured)
        worst = float(np.max(np.abs(diff[seen]))) if np.any(seen) else 0.0
        entry = {"teslameter_mT": [None if not s else float(v) for v, s in zip(measured, seen)],
                 "predicted_mT": predicted.tolist(), "field_diff_mT": round(worst, 6)}
        if worst > self.tolerance_mT:
            self.off_rows += 1
            axis = "xyz"[int(np.nanargmax(np.where(seen, np.abs(diff), np.nan)))]
            if self.off_rows >= self.rows_allowed:
                raise RigFault(f"teslameter: the field at {self.position_mm} mm differs from the coil model by "
                               f"{worst:.3f} mT on {axis} (tolerance_mT {self.tolerance_mT:g}) for "
                               f"{self.off_rows} rows in a row")
        else:
            self.off_rows = 0
        return entry
