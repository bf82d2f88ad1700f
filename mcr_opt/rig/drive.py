"""The three coil axes as the run loop drives them: start, set a row, check the
read-back and the teslameter, switch polarity relays, and ramp down on the way out.

Without ``[coil.electrics]`` this is the generic stream of docs/rig.md unchanged: ``CURR 0``,
``OUTP ON``; one set per row; ``CURR 0``, ``OUTP OFF`` at the end. With it (required by
``kepco-bop`` and ``tdk-genesys``):

- start: each supply ``configure``\\ d with its compliance, zeroed, output on; each
  polarity relay read (``POL?``);
- each row, before the new currents: every supply read back (the previous row's current
  after one whole period, which the slew check guarantees is enough) and compared with
  what was sent; off by more than ``tolerance_A`` in two rows in a row is a fault; the
  teslameter, if any, compared with the coil model at the read-back currents;
- each row: every step checked against the slew bound once more (the last guard
  before the wire); a unipolar axis whose sign changes is zeroed, read back until below
  1 % of its rating, its relay switched and confirmed (``POL?``), then set;
- the way out: a ramp to zero within the slew bound, a read-back wait until every axis is
  below 1 % of its rating (bounded), then output off; each command in its own try.
"""

from __future__ import annotations

from abc import abstractmethod

import numpy as np

from .protocols import Instrument, add_kind, format_current
from .transport import BadReply, RigFault

AXES = ("x", "y", "z")
# A polarity relay switches only below this share of the axis's rating (docs/rig.md).
SWITCH_FRACTION = 0.01
# Default read-back tolerance with [coil.electrics]: this share of the rating.
READBACK_FRACTION = 0.02
# Shutdown ramp: one setpoint every this many seconds (or every period, if shorter).
RAMP_STEP_S = 0.05
# Read-back poll interval while waiting for a current to reach zero.
POLL_S = 0.005


class PolarityRelay(Instrument):
    """The relay that gives a unipolar supply's axis its sign: ``switch('+'|'-')``, ``read()``."""

    @abstractmethod
    def switch(self, sign: str) -> None:
        """Set the polarity (the drive calls this only at zero current)."""

    @abstractmethod
    def read(self) -> str:
        """The polarity the relay reports: '+' or '-'."""


RELAY_PROTOCOLS: dict[str, type[PolarityRelay]] = {}
add_kind(PolarityRelay, RELAY_PROTOCOLS)


def attempt(calls, arguments) -> str:
    """Run each call in its own try; "ok" or the errors joined (the shutdown's rule)."""
    errors = []
    for call, args in zip(calls, arguments):
        try:
            call(*args)
        except BaseException as exc:  # noqa: BLE001 - keep going: the next command may work
            errors.append(f"{getattr(call, '__name__', 'call')}: {exc}")
    return "; ".join(errors) or "ok"


def _sign(amps: float, current: str) -> str:
    """The polarity a current needs, as it will be sent (a current that goes out as
    0.0000 keeps the present one: no relay switches for a rounding residue)."""
    sent = float(format_current(amps))
    return current if sent == 0 else ("+" if sent > 0 else "-")


class CoilDrive:
    """Drives ``supplies`` (filled by the runner as it opens them, x, y, z) for a rig."""

    def __init__(self, rig, supplies: list, clock, sleep):
        self.rig = rig
        self.supplies = supplies
        self.clock = clock
        self.sleep = sleep
        self.electrics = rig.electrics
        self.relays: dict[int, PolarityRelay] = {}
        self.polarity = ["+", "+", "+"]
        self.sent = np.zeros(3)  # the signed current last commanded on each axis
        self.field_check = None
        self.started = False
        self._off_rows = np.zeros(3, dtype=int)
        self.period = 1.0 / rig.rate_hz
        tol = rig.readback_tolerance_A
        self.tolerance_A = (np.asarray(rig.max_current_A) * READBACK_FRACTION if tol is None
                            else np.full(3, float(tol)))

    # ------------------------------------------------------------------ opening
    def open_extras(self, link_factory, links: dict) -> dict:
        """Open the polarity relays and the teslameter (into ``links``, which the runner
        closes); identify them before any current flows. Returns their identities."""
        from .teslameter import FieldCheck

        idn = {}
        for k, dev in enumerate(self.rig.polarity):
            if dev is None:
                continue
            links[dev.name] = link_factory(dev)
            self.relays[k] = dev.protocol(links[dev.name], dev.options)
            self.polarity[k] = self.relays[k].read()
            idn[dev.name] = f"polarity {self.polarity[k]}"
        t = self.rig.teslameter
        if t is not None:
            links[t.device.name] = link_factory(t.device)
            meter = t.device.protocol(links[t.device.name], t.device.options)
            idn[t.device.name] = meter.start()
            self.field_check = FieldCheck(meter, self.rig.coil, t.tolerance_mT, t.position_mm)
        return idn

    def start(self) -> None:
        """Configure (with electrics), zero and switch on every supply."""
        for k, supply in enumerate(self.supplies):
            if self.electrics is not None:
                supply.configure(float(self.electrics.compliance_V[k]))
            supply.zero()
            supply.output(True)
        self.started = True

    # ------------------------------------------------------------------ rows
    def before_row(self, index: int) -> dict:
        """The settled read-back (with electrics) and teslameter check before row
        ``index``'s currents; the field is predicted from the read-back currents, or
        without electrics from the commanded ones."""
        entry, currents = {}, self.sent
        if self.electrics is not None:
            currents = np.array([self._signed_readback(k) for k in range(3)])
            off = np.abs(currents - self.sent) > self.tolerance_A
            self._off_rows = np.where(off, self._off_rows + 1, 0)
            entry["settled_A"] = currents.tolist()
            for k in np.flatnonzero(self._off_rows >= 2):
                raise BadReply(f"{AXES[k]}: reads {currents[k]:.4f} A, set {self.sent[k]:.4f} A, for two rows "
                               f"in a row (beyond tolerance_A {self.tolerance_A[k]:g}; an open or shorted coil, "
                               "or a supply in a limit)")
        if self.field_check is not None:
            entry.update(self.field_check.check(currents))
        return entry

    def set(self, index: int, currents) -> dict:
        """Send one row's currents (already checked against the limits)."""
        currents = np.asarray(currents, dtype=float)
        if self.electrics is None:
            for supply, amps in zip(self.supplies, currents):
                supply.set_current(float(amps))
            self.sent = currents.copy()
            return {}
        for k, axis in enumerate(AXES):
            if not self.electrics.step_allowed(k, self.sent[k], currents[k], self.period):
                raise RigFault(f"row {index}: refusing to send I_{axis} {self.sent[k]:.4f} -> {currents[k]:.4f} A: "
                               f"beyond the slew bound {self.electrics.max_change_A(k, self.sent[k], currents[k], self.period):.4f} A")
        entry = {}
        flips = [k for k in self.relays if _sign(currents[k], self.polarity[k]) != self.polarity[k]]
        if flips:
            entry["polarity"] = self._switch(flips, currents)
        for k, supply in enumerate(self.supplies):
            self.sent[k] = currents[k]
            supply.set_current(abs(float(currents[k])) if k in self.relays else float(currents[k]))
        return entry

    def _signed_readback(self, k: int) -> float:
        value = self.supplies[k].read_current()
        return (-1.0 if self.polarity[k] == "-" else 1.0) * abs(value) if k in self.relays else value

    def _wait_below(self, axes, limit_s: float) -> dict:
        """Poll the read-back of ``axes`` until each is below 1 % of its rating; returns
        the last reading per axis; RigFault when one is not there within ``limit_s``."""
        end = self.clock() + limit_s
        last = {}
        pending = list(axes)
        while True:
            for k in list(pending):
                last[k] = abs(self.supplies[k].read_current())
                if last[k] < SWITCH_FRACTION * self.rig.max_current_A[k]:
                    pending.remove(k)
            if not pending:
                return last
            if self.clock() > end:
                k = pending[0]
                raise RigFault(f"{AXES[k]}: read-back {last[k]:.4f} A still above 1 % of the rating "
                               f"{self.rig.max_current_A[k]:g} A {limit_s:.3f} s after zero was set")
            self.sleep(POLL_S)

    def _zero_time_s(self, axes) -> float:
        """The time the coils need to reach zero from their present currents (the down
        bound's ramp time, at least one poll) plus the reply timeout."""
        e = self.electrics
        worst = max(abs(self.sent[k]) * e.inductance_H[k] / e.compliance_V[k] for k in axes)
        return worst + POLL_S + self.rig.reply_timeout_s

    def _switch(self, flips, currents) -> list[dict]:
        """Zero the flipping axes, wait for their read-back below 1 % of the rating, then
        switch and confirm each relay. Never switches with current flowing."""
        for k in flips:
            self.supplies[k].zero()
        limit = self._zero_time_s(flips)
        for k in flips:
            self.sent[k] = 0.0
        readings = self._wait_below(flips, limit)
        log = []
        for k in flips:
            new = _sign(currents[k], self.polarity[k])
            self.relays[k].switch(new)
            got = self.relays[k].read()
            if got != new:
                raise BadReply(f"polarity {AXES[k]}: POL? answered {got!r} after 'POL {new}'")
            self.polarity[k] = new
            log.append({"axis": AXES[k], "to": new, "readback_A": round(readings[k], 6),
                        "rating_A": float(self.rig.max_current_A[k])})
        return log

    # ------------------------------------------------------------------ shutdown
    def shutdown(self) -> dict:
        """Zero and switch off every opened supply; with electrics, ramp down within the
        slew bound and wait (bounded) for zero current before the outputs go off."""
        result = {}
        opened = list(enumerate(self.supplies))
        if self.electrics is None:
            for k, supply in opened:
                result[AXES[k]] = attempt((supply.zero, supply.output), ((), (False,)))
        else:
            errors = {k: [] for k, _ in opened}
            dt = min(self.period, RAMP_STEP_S)
            steps = self.electrics.ramp_to_zero(self.sent, dt) if self.started else []
            for step in steps[:-1]:  # the last step is zero: sent by zero() below
                for k, supply in opened:
                    if not errors[k] and step[k] != self.sent[k]:
                        self.sent[k] = step[k]
                        amps = abs(step[k]) if k in self.relays else step[k]
                        errors[k] += _errors(attempt((supply.set_current,), ((float(amps),),)))
                self.sleep(dt)
            for k, supply in opened:
                errors[k] += _errors(attempt((supply.zero,), ((),)))
                self.sent[k] = 0.0
            alive = [k for k, _ in opened if not errors[k]]
            if self.started and alive:
                errors[alive[0]] += _errors(attempt((self._wait_below,), ((alive, self._zero_time_s(alive)),)))
            for k, supply in opened:
                errors[k] += _errors(attempt((supply.output,), ((False,),)))
                result[AXES[k]] = "; ".join(errors[k]) or "ok"
        for axis in AXES[len(self.supplies):]:
            result[axis] = "not opened"
        return result


def _errors(text: str) -> list[str]:
    return [] if text == "ok" else [text]
