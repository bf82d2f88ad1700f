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
- each row: every change checked once more against the time the row has (the last
  guard before the wire: :meth:`~mcr_opt.rig.slew.Electrics.change_time_s`, the supply's
  real behaviour); a unipolar axis whose sign changes is zeroed and held at zero for
  5 L/R (its supply's shunt may not see the coil's freewheeling current, so a read-back
  of zero proves nothing alone), read back below 1 % of its rating and, with a
  teslameter, seen at zero by it; then its relay switched, given its switching time,
  confirmed (``POL?``), and set;
- the way out: a ramp to zero within the slew bound on a supply that sinks, zero at once
  on one that cannot (the coil decays by itself), a read-back wait until every axis is
  below 1 % of its rating (bounded), 5 L/R at zero on an axis that cannot sink, then
  output off; each command in its own try.
"""

from __future__ import annotations

from abc import abstractmethod

import numpy as np

from .protocols import Instrument, add_kind
from .slew import RELAY_WAIT_TAU, first_signs, sent_sign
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


_sign = sent_sign
# Slack of the runtime feasibility check over the planned one (the row's commands take
# a few milliseconds after the row's deadline, from which the plan counts the time at zero).
_BUDGET_SLACK_S = 0.02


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
        self._zero_at: list = [None, None, None]  # clock() when each axis's setpoint went to zero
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
            self.field_check = FieldCheck(meter, t.field_model or self.rig.coil, t.tolerance_mT, t.position_mm,
                                          probe_axes=t.probe_axes)
        return idn

    def start(self, rows=()) -> dict:
        """Configure (with electrics), zero and switch on every supply; then set each
        polarity relay to the sign of its axis's first non-zero current in ``rows`` (at
        zero setpoint, after 5 L/R: the coil's current before the start is unknown), so
        that no row switches a relay the schedule check did not count."""
        for k, supply in enumerate(self.supplies):
            if self.electrics is not None:
                supply.configure(float(self.electrics.compliance_V[k]))
            supply.zero()
            self._zero_at[k] = self.clock()
            supply.output(True)
        self.started = True
        want = first_signs(rows) if rows else ("+", "+", "+")
        flips = [k for k in self.relays if self.polarity[k] != want[k]]
        if not flips:
            return {}
        return {"polarity": self._switch(flips, {k: 1.0 if want[k] == "+" else -1.0 for k in flips},
                                         self.clock() + self._zero_wait_s(flips))}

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

    def set(self, index: int, currents, budget_s: float | None = None) -> dict:
        """Send one row's currents (already checked against the limits); ``budget_s``: the
        time the row holds (default one period), in which every change must be reachable."""
        currents = np.asarray(currents, dtype=float)
        if self.electrics is None:
            for supply, amps in zip(self.supplies, currents):
                supply.set_current(float(amps))
            self.sent = currents.copy()
            return {}
        budget = self.period if budget_s is None else float(budget_s)
        now = self.clock()
        flips = [k for k in self.relays if _sign(currents[k], self.polarity[k]) != self.polarity[k]]
        for k, axis in enumerate(AXES):
            zero_for = now - self._zero_at[k] if self._zero_at[k] is not None else 0.0
            need, how = self.electrics.change_time_s(k, self.sent[k], currents[k], flip=k in flips,
                                                     zero_for_s=zero_for)
            if need > budget + _BUDGET_SLACK_S:
                raise RigFault(f"row {index}: refusing to send I_{axis} {self.sent[k]:.4f} -> {currents[k]:.4f} A: "
                               f"it needs {need:.4g} s ({how}), the row holds {budget:.4g} s")
        entry = {}
        if flips:
            entry["polarity"] = self._switch(flips, currents, now + self._zero_wait_s(flips))
        for k, supply in enumerate(self.supplies):
            self.sent[k] = currents[k]
            supply.set_current(abs(float(currents[k])) if k in self.relays else float(currents[k]))
            self._note_zero(k)
        return entry

    def _note_zero(self, k: int) -> None:
        """Keep when axis ``k``'s setpoint went to zero (None while it is not at zero)."""
        if float(f"{self.sent[k]:.4f}") != 0:
            self._zero_at[k] = None
        elif self._zero_at[k] is None:
            self._zero_at[k] = self.clock()

    def _zero_wait_s(self, axes) -> float:
        """How long from now until every axis in ``axes`` has been at zero setpoint for 5 L/R."""
        now, wait = self.clock(), 0.0
        for k in axes:
            since = self._zero_at[k] if self._zero_at[k] is not None else now
            wait = max(wait, since + RELAY_WAIT_TAU * self.electrics.tau_s(k) - now)
        return wait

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

    def _field_zero(self, flips) -> dict:
        """With a teslameter, each flipping axis's current as the field shows it (the other
        axes at what they were sent); waits (bounded: one L/R and the reply timeout) until
        each is below 1 % of its rating. Returns the estimates; RigFault if one stays."""
        if self.field_check is None:
            return {}
        limit = max(self.electrics.tau_s(k) for k in flips) + self.rig.reply_timeout_s
        end = self.clock() + limit
        while True:
            seen = self.field_check.axis_currents_A(flips, self.sent)
            high = [k for k in flips if abs(seen[k]) >= SWITCH_FRACTION * self.rig.max_current_A[k]]
            if not high:
                return seen
            if self.clock() > end:
                k = high[0]
                raise RigFault(f"polarity {AXES[k]}: the teslameter still sees {seen[k]:.4f} A in coil {AXES[k]} "
                               f"(above 1 % of the rating {self.rig.max_current_A[k]:g} A) {limit:.3f} s after "
                               "5 L/R at zero setpoint: the relay is not switched")
            self.sleep(POLL_S)

    def _switch(self, flips, currents, not_before: float) -> list[dict]:
        """Zero the flipping axes, hold them at zero until ``not_before`` (5 L/R at zero
        setpoint), wait for their read-back below 1 % of the rating and, with a
        teslameter, its field at zero on those axes; then switch each relay, give it its
        switching time and confirm it. Never switches with current flowing."""
        for k in flips:
            if float(f"{self.sent[k]:.4f}") != 0:
                self.supplies[k].zero()
            self.sent[k] = 0.0
            self._note_zero(k)
        while self.clock() < not_before:
            self.sleep(min(POLL_S * 10, not_before - self.clock()))
        limit = self._zero_time_s(flips)
        readings = self._wait_below(flips, limit)
        seen = self._field_zero(flips)
        log = []
        for k in flips:
            new = _sign(currents[k], self.polarity[k])
            self.relays[k].switch(new)
            if self.electrics.relay_time_s[k] > 0:
                self.sleep(float(self.electrics.relay_time_s[k]))
            got = self.relays[k].read()
            if got != new:
                raise BadReply(f"polarity {AXES[k]}: POL? answered {got!r} after 'POL {new}'")
            self.polarity[k] = new
            item = {"axis": AXES[k], "to": new, "readback_A": round(readings[k], 6),
                    "rating_A": float(self.rig.max_current_A[k])}
            if k in seen:
                item["field_current_A"] = round(float(seen[k]), 6)
            log.append(item)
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
            e = self.electrics
            dt = min(self.period, RAMP_STEP_S)
            # a supply that cannot sink gets zero at once: lowering it stepwise would not
            # make its coil fall any faster (the L/R decay does, whatever is set)
            free = [k for k, _ in opened if not e.can_sink(k)]
            for k in free:
                errors[k] += _errors(attempt((self.supplies[k].zero,), ((),)))
                self.sent[k] = 0.0
                self._note_zero(k)
            steps = e.ramp_to_zero(self.sent, dt) if self.started else []
            for step in steps[:-1]:  # the last step is zero: sent by zero() below
                for k, supply in opened:
                    if not errors[k] and step[k] != self.sent[k]:
                        self.sent[k] = step[k]
                        amps = abs(step[k]) if k in self.relays else step[k]
                        errors[k] += _errors(attempt((supply.set_current,), ((float(amps),),)))
                self.sleep(dt)
            for k, supply in opened:
                if k not in free:
                    errors[k] += _errors(attempt((supply.zero,), ((),)))
                    self.sent[k] = 0.0
                    self._note_zero(k)
            alive = [k for k, _ in opened if not errors[k]]
            if self.started and alive:
                errors[alive[0]] += _errors(attempt((self._wait_below,), ((alive, self._zero_time_s(alive)),)))
            if self.started:  # the freewheeling current its shunt may not see: 5 L/R at zero
                waiting = [k for k in free if not errors[k]]
                if waiting:
                    wait = self._zero_wait_s(waiting)
                    if wait > 0:
                        attempt((self.sleep,), ((wait,),))
            for k, supply in opened:
                errors[k] += _errors(attempt((supply.output,), ((False,),)))
                result[AXES[k]] = "; ".join(errors[k]) or "ok"
        for axis in AXES[len(self.supplies):]:
            result[axis] = "not opened"
        return result


def _errors(text: str) -> list[str]:
    return [] if text == "ok" else [text]
