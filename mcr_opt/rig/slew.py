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

A supply that cannot sink (``supply_sinks = false``: a unipolar Genesys) cannot put -V_c
across the coil: once its setpoint is lowered the coil freewheels, ``L dI/dt = -R I``, and
its current decays with the time constant L/R, whatever the supply does. The time a row's
change needs (:meth:`Electrics.change_time_s`) is then the decay's, and a sign change
through a polarity relay waits ``5 L/R`` at zero setpoint (the current is then below
``exp(-5)`` = 0.7 % of where it was, so below 1 % of the rating), the relay's switching
time, and the rise (docs/rig.md, "Feasibility of every row").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import InputError
from ..fileio import check_array

AXES = ("x", "y", "z")
# Currents go out with 0.1 mA resolution (protocols.format_current): a step computed
# exactly at the bound may round up by this much.
FORMAT_SLACK_A = 1e-4
# A polarity relay switches only after this many time constants L/R at zero setpoint.
RELAY_WAIT_TAU = 5.0
# "At zero": below this share of the axis's rating (the relay's switching threshold).
ZERO_FRACTION = 0.01
# Round trips of the commands of a relay switch (zero, read-backs, POL, POL?, set), counted
# in the row's budget beside the physics.
SWITCH_OVERHEAD_S = 0.02


@dataclass(frozen=True)
class Electrics:
    """Per-axis coil electrics of ``[coil.electrics]`` (x, y, z)."""

    inductance_H: np.ndarray
    resistance_ohm: np.ndarray
    compliance_V: np.ndarray
    # Whether each axis's supply can drive -V_c (sink current): None until the rig file's
    # supplies are known (default: a bipolar supply sinks, a unipolar one does not).
    sinks: np.ndarray | None = None
    relay_time_s: np.ndarray = field(default_factory=lambda: np.zeros(3))  # each axis's polarity relay switching time (0: no relay)
    rating_A: np.ndarray | None = None  # max_current_A: "at zero" is below ZERO_FRACTION of it

    def resolved(self, sinks, relay_time_s, rating_A) -> "Electrics":
        """This table with the supplies' defaults filled in (``sinks`` where not given)."""
        own = self.sinks if self.sinks is not None else np.asarray(sinks, dtype=bool)
        return replace(self, sinks=np.asarray(own, dtype=bool), relay_time_s=np.asarray(relay_time_s, float),
                       rating_A=np.asarray(rating_A, float))

    def can_sink(self, k: int) -> bool:
        return True if self.sinks is None else bool(self.sinks[k])

    def tau_s(self, k: int) -> float:
        """L/R of axis ``k`` (infinite without resistance: a freewheeling coil never decays)."""
        R = self.resistance_ohm[k]
        return float(self.inductance_H[k] / R) if R > 0 else math.inf

    def zero_A(self, k: int) -> float:
        return ZERO_FRACTION * float(self.rating_A[k]) if self.rating_A is not None else 0.0

    def rise_time_s(self, k: int, a: float, b: float) -> float:
        """From magnitude ``a`` up to ``b`` (>= a) at full compliance, conservatively
        (the rate at the larger current: ``L (b - a) / (V_c - R b)``); inf if the
        compliance cannot hold ``b``."""
        L, R, V = self.inductance_H[k], self.resistance_ohm[k], self.compliance_V[k]
        if b <= a:
            return 0.0
        head = V - R * b
        return float(L * (b - a) / head) if head > 0 else math.inf

    def decay_time_s(self, k: int, a: float, b: float) -> float:
        """A freewheeling coil from magnitude ``a`` down to ``b`` (or, for a ``b`` below
        the zero threshold, down to the threshold): ``(L/R) ln(a / b)``."""
        floor = max(b, self.zero_A(k))
        if a <= floor:
            return 0.0
        if floor <= 0:
            return math.inf
        return self.tau_s(k) * math.log(a / floor)

    def relay_switch_s(self, k: int) -> float:
        """What a polarity switch of axis ``k`` costs at zero setpoint: 5 L/R, the relay's
        own time and the commands' round trips."""
        return RELAY_WAIT_TAU * self.tau_s(k) + float(self.relay_time_s[k]) + SWITCH_OVERHEAD_S

    def change_time_s(self, k: int, a: float, b: float, flip: bool = False,
                      zero_for_s: float = 0.0) -> tuple[float, str]:
        """(seconds, how) axis ``k`` needs from the signed current ``a`` to ``b`` with its
        supply's real behaviour. ``flip``: the polarity relay must switch first (zero,
        5 L/R at zero setpoint of which ``zero_for_s`` have passed already, the relay's
        time, then the rise); a supply that cannot sink falls by the L/R decay only; one
        that sinks takes the slew bound ``L |b - a| / (V_c - R max(|a|, |b|))``."""
        sinks = self.can_sink(k)
        A, B = abs(a), abs(b)
        if flip:
            wait = max(0.0, RELAY_WAIT_TAU * self.tau_s(k) - zero_for_s) if zero_for_s < math.inf else 0.0
            rise = self.rise_time_s(k, 0.0, B)
            total = wait + float(self.relay_time_s[k]) + SWITCH_OVERHEAD_S + rise
            return total, (f"a polarity switch: {wait:.4g} s more at zero (5 L/R = {RELAY_WAIT_TAU * self.tau_s(k):.4g} s), "
                           f"the relay {self.relay_time_s[k]:g} s, the rise to {B:.4g} A {rise:.4g} s")
        if sinks:
            head = self.compliance_V[k] - self.resistance_ohm[k] * max(A, B)
            if head <= 0:
                return math.inf, "the compliance cannot hold the current"
            return float(self.inductance_H[k] * max(0.0, abs(b - a) - FORMAT_SLACK_A) / head), "the slew bound"
        if a * b < 0:  # a bipolar supply that cannot sink: decay to zero, then rise the other way
            fall, rise = self.decay_time_s(k, A, 0.0), self.rise_time_s(k, 0.0, B)
            return fall + rise, f"the L/R decay to zero {fall:.4g} s (the supply cannot sink), the rise {rise:.4g} s"
        if B >= A:
            return self.rise_time_s(k, A, max(A, B - FORMAT_SLACK_A)), "the rise"
        return self.decay_time_s(k, A, B), f"the L/R decay (L/R = {self.tau_s(k):.4g} s; the supply cannot sink)"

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
        sink = "" if self.sinks is None or self.sinks[k] else ", a supply that cannot sink"
        return (f"{self.inductance_H[k] * 1e3:g} mH, {self.resistance_ohm[k]:g} ohm, "
                f"compliance {self.compliance_V[k]:g} V{sink}")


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

    sinks = sec.raw("supply_sinks", default=None)
    if sinks is not None:
        if isinstance(sinks, bool):
            sinks = [sinks] * 3
        if not (isinstance(sinks, list) and len(sinks) == 3 and all(isinstance(v, bool) for v in sinks)):
            raise sec.error("supply_sinks", "must be true, false or three of them (x, y, z)")
        sinks = np.array(sinks, dtype=bool)
    e = Electrics(per_axis("inductance_mH") * 1e-3, per_axis("resistance_ohm", allow_zero=True),
                  per_axis("compliance_V"), sinks)
    sec.finish()
    return e


@dataclass(frozen=True)
class RowTiming:
    """When each row starts (seconds from the first) and how long it holds; the rows that
    needed a dwell, with why."""

    start_s: tuple[float, ...]
    duration_s: tuple[float, ...]
    dwell: tuple[dict, ...] = ()


def sent_sign(amps: float, current: str) -> str:
    """The polarity a current needs, as it will be sent (a current that goes out as
    0.0000 keeps the present one: no relay switches for a rounding residue)."""
    sent = float(f"{float(amps):.4f}")  # as protocols.format_current sends it
    return current if sent == 0 else ("+" if sent > 0 else "-")


def plan_row_times(rows, electrics: Electrics | None, rate_hz: float, relays, allow_dwell: bool,
                   file, rig_file) -> RowTiming:
    """Check that every row's change from the row before (row 0: from the 0 A of the
    start), sign changes included, is reachable within the row's time with the supply's
    real behaviour (:meth:`Electrics.change_time_s`); the row's time is one period, or,
    where the rig file allows dwell (``[timing] allow_dwell``), as many whole periods as
    the change needs. Refused (InputError naming the row, the axis and the time it
    needs) otherwise; nothing has been opened yet. ``relays``: per axis, whether its sign
    comes from a polarity relay (the start sets each relay to the sign of its axis's first
    non-zero current, before any row: :func:`first_signs`)."""
    period = 1.0 / rate_hz
    starts, durations, dwell = [], [], []
    t = 0.0
    previous = np.zeros(3)
    polarity = list(first_signs(rows))
    zero_since = [0.0, 0.0, 0.0]  # when each axis's setpoint went to zero (None: not at zero)
    for row in rows:
        need, worst = 0.0, None
        flips = [False] * 3
        if electrics is not None:
            for k, axis in enumerate(AXES):
                a, b = previous[k], row.currents_A[k]
                flips[k] = bool(relays[k]) and sent_sign(b, polarity[k]) != polarity[k]
                zero_for = t - zero_since[k] if zero_since[k] is not None else 0.0
                seconds, how = electrics.change_time_s(k, a, b, flip=flips[k], zero_for_s=zero_for)
                if worst is None or seconds > need:
                    need, worst = seconds, (k, axis, a, b, seconds, how)
        periods = 1
        if need > period * (1 + 1e-9):
            k, axis, a, b, seconds, how = worst
            key = f"{row.key or f'schedule[{row.index}]'}.field_T"
            if not math.isfinite(seconds):
                raise InputError(file, key, f"row {row.index}, axis {axis}: I_{axis} {a:.4g} -> {b:.4g} A can never "
                                 f"be reached ({how}; {electrics.describe(k)}, [coil.electrics] of {rig_file}; "
                                 "docs/rig.md, feasibility)")
            if not allow_dwell:
                raise InputError(file, key, f"row {row.index}, axis {axis}: I_{axis} changes {a:.4g} -> {b:.4g} A, "
                                 f"which needs {seconds:.4g} s ({how}), more than the row's one period ({period:g} s) "
                                 f"({electrics.describe(k)}, [coil.electrics] of {rig_file}; [timing] allow_dwell = true "
                                 "holds such rows longer; docs/rig.md, feasibility)")
            periods = int(math.ceil(need / period - 1e-9))
            dwell.append({"row": row.index, "axis": axis, "needs_s": round(seconds, 6),
                          "dwell_s": round((periods - 1) * period, 6), "why": how})
        for k in range(3):
            if flips[k]:
                polarity[k] = sent_sign(row.currents_A[k], polarity[k])
            if float(f"{float(row.currents_A[k]):.4f}") == 0:
                zero_since[k] = t if zero_since[k] is None else zero_since[k]
            else:
                zero_since[k] = None
        starts.append(t)
        durations.append(periods * period)
        t += periods * period
        previous = np.asarray(row.currents_A, dtype=float)
    return RowTiming(tuple(starts), tuple(durations), tuple(dwell))


def first_signs(rows) -> tuple[str, str, str]:
    """Per axis, the sign of its first current that goes out non-zero ('+' if none): the
    polarity the start sets each relay to."""
    out = []
    for k in range(3):
        sign = "+"
        for row in rows:
            sent = float(f"{float(row.currents_A[k]):.4f}")
            if sent != 0:
                sign = "+" if sent > 0 else "-"
                break
        out.append(sign)
    return tuple(out)


def check_schedule_slew(rows, electrics: Electrics, rate_hz: float, file, rig_file) -> None:
    """Refuse a schedule with a row beyond the slew bound in one period (no relays, no
    dwell): :func:`plan_row_times` with the defaults."""
    plan_row_times(rows, electrics, rate_hz, (False, False, False), False, file, rig_file)
