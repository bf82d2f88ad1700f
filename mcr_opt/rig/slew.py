"""How fast a coil's current may change: the slew bound of an RL load on a supply with
a compliance voltage, and the schedule check and shutdown ramp built on it.

A coil axis is an inductance L in series with a resistance R, driven by a supply in
current mode whose output voltage is limited to +-V_c (its compliance). Kirchhoff:
``L dI/dt = V - R I`` with ``|V| <= V_c``. docs/rig.md ("Slew limits") derives the two
bounds used here; both are implicit in the current at the end of the step, which makes
them conservative against the exact RL response (``1 - exp(-x) >= x / (1 + x)``):

- any change from ``a`` to ``b`` within ``dt`` (a sign change included):
  ``|b - a| <= (V_c - R max(|a|, |b|)) / L * dt``;
- a change towards zero (``|b| < |a|``, same sign), which the resistance helps:
  ``|a| - |b| <= (V_c + R |b|) / L * dt``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..fileio import check_array

AXES = ("x", "y", "z")
# Currents go out with 0.1 mA resolution (protocols.format_current): a step computed
# exactly at the bound may round up by this much.
FORMAT_SLACK_A = 1e-4


@dataclass(frozen=True)
class Electrics:
    """Per-axis coil electrics of ``[coil.electrics]`` (x, y, z)."""

    inductance_H: np.ndarray
    resistance_ohm: np.ndarray
    compliance_V: np.ndarray

    def max_change_A(self, k: int, a: float, b: float, dt: float) -> float:
        """Largest ``|b - a|`` axis ``k`` may take in ``dt`` seconds (<= 0: ``max(|a|, |b|)``
        is at or beyond ``V_c / R``, the most the compliance can hold at all)."""
        L, R, V = self.inductance_H[k], self.resistance_ohm[k], self.compliance_V[k]
        return float((V - R * max(abs(a), abs(b))) / L * dt)

    def step_allowed(self, k: int, a: float, b: float, dt: float) -> bool:
        return abs(b - a) <= self.max_change_A(k, a, b, dt) + FORMAT_SLACK_A

    def towards_zero_A(self, k: int, a: float, dt: float) -> float:
        """The current ``b`` (same sign as ``a``, ``|b| <= |a|``) that the down bound allows
        after ``dt``: the solution of ``|a| - |b| = (V_c + R |b|) / L dt``, or 0."""
        L, R, V = self.inductance_H[k], self.resistance_ohm[k], self.compliance_V[k]
        magnitude = (abs(a) - V * dt / L) / (1.0 + R * dt / L)
        return float(np.sign(a) * max(0.0, magnitude))

    def ramp_to_zero(self, currents, dt: float) -> list[np.ndarray]:
        """Setpoints, one every ``dt``, from ``currents`` down to exactly zero on every
        axis, each step within the down bound. Its length is at most
        ``ceil(max_k |I_k| L_k / (V_c,k dt))`` (the resistance only shortens it)."""
        now = np.asarray(currents, dtype=float).copy()
        steps = []
        while np.any(now != 0.0):
            now = np.array([self.towards_zero_A(k, now[k], dt) for k in range(3)])
            steps.append(now.copy())
        return steps

    def ramp_time_bound_s(self, currents, dt: float) -> float:
        """Upper bound of :meth:`ramp_to_zero`'s duration (its steps times ``dt``)."""
        worst = max(abs(float(c)) * L / V for c, L, V in zip(currents, self.inductance_H, self.compliance_V))
        return float(np.ceil(worst / dt - 1e-12) * dt)

    def describe(self, k: int) -> str:
        return (f"{self.inductance_H[k] * 1e3:g} mH, {self.resistance_ohm[k]:g} ohm, "
                f"compliance {self.compliance_V[k]:g} V")


def read_electrics(sec) -> Electrics:
    """The ``[coil.electrics]`` table (a :class:`mcr_opt.fileio.Section`): three numbers
    (or one for all axes) each of ``inductance_mH``, ``resistance_ohm``, ``compliance_V``."""
    def per_axis(name, allow_zero=False):
        value = sec.raw(name, required=True)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value] * 3
        arr = check_array(value, sec.file, sec.key(name), (3,))
        if np.any(arr < 0) or (not allow_zero and np.any(arr <= 0)):
            raise sec.error(name, "must be > 0" if not allow_zero else "must be >= 0")
        return arr

    e = Electrics(per_axis("inductance_mH") * 1e-3, per_axis("resistance_ohm", allow_zero=True),
                  per_axis("compliance_V"))
    sec.finish()
    return e


def check_schedule_slew(rows, electrics: Electrics, rate_hz: float, file, rig_file) -> None:
    """Refuse (InputError naming the row and the axis) a schedule with a row whose
    current change from the row before (row 0: from the 0 A of the start) exceeds the
    slew bound over one period; nothing has been opened yet."""
    dt = 1.0 / rate_hz
    previous = np.zeros(3)
    for row in rows:
        for k, axis in enumerate(AXES):
            a, b = previous[k], row.currents_A[k]
            if electrics.step_allowed(k, a, b, dt):
                continue
            bound = electrics.max_change_A(k, a, b, dt)
            if bound <= 0:
                why = (f"|I_{axis}| = {max(abs(a), abs(b)):.4g} A needs more than the compliance "
                       f"can hold ({electrics.compliance_V[k]:g} V / {electrics.resistance_ohm[k]:g} ohm)")
            else:
                why = (f"I_{axis} changes {a:.4g} -> {b:.4g} A in one period ({dt:g} s); coil {axis} "
                       f"can change by at most {bound:.4g} A there")
            raise InputError(file, f"{row.key or f'schedule[{row.index}]'}.field_T",
                             f"row {row.index}, axis {axis}: {why} ({electrics.describe(k)}, "
                             f"[coil.electrics] of {rig_file}; docs/rig.md, slew limits)")
        previous = np.asarray(row.currents_A, dtype=float)
