"""The teslameter cross-check: the field measured at a known point of the workspace
against the coil model's prediction, every row (docs/rig.md, "Teslameter").

:class:`Teslameter` is the kind of instrument (protocols ``lakeshore-f71``,
``lakeshore-475`` in :mod:`mcr_opt.rig.drivers`); :class:`FieldCheck` is the check the
runner makes with it: the field predicted at the probe's pose from the currents the
supplies read back (or, without ``[coil.electrics]``, were sent) - the field map at the
probe (``[teslameter] field_map``, a COIL.toml fitted there) or else the coil model,
turned into the probe's axes (``probe_axes``) - against the probe's reading; a difference
beyond ``tolerance_mT`` on any measured axis in two rows in a row is a fault (the run
stops, coils to zero). A one-axis probe (the Lake Shore 475) must be turned so that every
coil axis has a share of its measured axis (:func:`check_every_axis_seen`), so that a
fault on any coil shows in its one reading.
"""

from __future__ import annotations

import math
from abc import abstractmethod

import numpy as np

from ..errors import InputError
from .protocols import Instrument, add_kind
from .transport import BadReply, RigFault


class Teslameter(Instrument):
    """A field probe: ``start`` once before any current flows, ``read_mT`` each row."""

    @abstractmethod
    def start(self) -> str:
        """Identify and set the units; return the identity."""

    @abstractmethod
    def read_mT(self) -> np.ndarray:
        """The field (x, y, z) in mT in the probe's axes; NaN on an axis it does not measure."""

    @classmethod
    def measured_axes(cls, options: dict) -> tuple[int, ...]:
        """The probe axes it measures (indices 0, 1, 2)."""
        return (0, 1, 2)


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


# A one-axis probe must see each coil axis with at least this share of its field per ampere.
MIN_SEEN_SHARE = 0.25


def check_every_axis_seen(coil, probe_axes, measured, file, key) -> None:
    """Refuse (InputError at ``key``) a probe whose measured axes (``measured``: indices
    into the probe's axes) see a coil axis by less than MIN_SEEN_SHARE of its field per
    ampere: a fault on that coil would not show."""
    P = np.asarray(probe_axes, dtype=float)[list(measured)]
    for k, axis in enumerate("xyz"):
        column = coil.mT_per_A[:, k]
        share = float(np.linalg.norm(P @ column) / max(np.linalg.norm(column), 1e-300))
        if share < MIN_SEEN_SHARE:
            raise InputError(file, key, f"the probe's measured axis sees coil {axis} by {share:.3g} of its field "
                                        f"(at least {MIN_SEEN_SHARE:g}): turn a one-axis probe so that every coil "
                                        "axis has a share of it (e.g. its axis along (1, 1, 1)/sqrt 3; docs/rig.md)")


class FieldCheck:
    """Each row: the teslameter's reading against the field predicted at its pose (the
    ``field_model`` there: a CoilModel, coil frame) at the read-back currents, in the
    probe's axes (``probe_axes``: rows are the probe's x, y, z in the coil frame)."""

    def __init__(self, meter: Teslameter, coil, tolerance_mT: float, position_mm, rows_allowed: int = 2,
                 probe_axes=None):
        self.meter = meter
        self.coil = coil
        self.tolerance_mT = float(tolerance_mT)
        self.position_mm = [float(v) for v in position_mm]
        self.rows_allowed = rows_allowed
        self.off_rows = 0
        self.P = np.eye(3) if probe_axes is None else np.asarray(probe_axes, dtype=float)

    def predicted_mT(self, currents_A) -> np.ndarray:
        """The field at the probe in its own axes."""
        return self.P @ self.coil.field_mT(currents_A)

    def axis_currents_A(self, axes, currents_A) -> dict:
        """The currents in coils ``axes`` as the field shows them, the other coils at
        ``currents_A``: a least-squares fit of the residual on their columns (probe axes,
        measured components only)."""
        measured = np.asarray(self.meter.read_mT(), dtype=float)
        base = np.asarray(currents_A, dtype=float).copy()
        base[list(axes)] = 0.0
        seen = np.isfinite(measured)
        residual = (measured - self.predicted_mT(base))[seen]
        G = (self.P @ self.coil.mT_per_A[:, list(axes)])[seen]
        fit = np.linalg.lstsq(G, residual, rcond=None)[0] if len(residual) else np.zeros(len(axes))
        return {k: float(v) for k, v in zip(axes, fit)}

    def check(self, currents_A) -> dict:
        """Read, compare, and return the log entry; raise RigFault on the second row in a
        row beyond the tolerance."""
        measured = np.asarray(self.meter.read_mT(), dtype=float)
        predicted = self.predicted_mT(currents_A)
        diff = measured - predicted
        seen = np.isfinite(measured)
        worst = float(np.max(np.abs(diff[seen]))) if np.any(seen) else 0.0
        entry = {"teslameter_mT": [None if not s else float(v) for v, s in zip(measured, seen)],
                 "predicted_mT": predicted.tolist(), "field_diff_mT": round(worst, 6)}
        if worst > self.tolerance_mT:
            self.off_rows += 1
            axis = "probe " + "xyz"[int(np.nanargmax(np.where(seen, np.abs(diff), np.nan)))]
            if self.off_rows >= self.rows_allowed:
                raise RigFault(f"teslameter: the field at {self.position_mm} mm differs from the coil model by "
                               f"{worst:.3f} mT on {axis} (tolerance_mT {self.tolerance_mT:g}) for "
                               f"{self.off_rows} rows in a row")
        else:
            self.off_rows = 0
        return entry
