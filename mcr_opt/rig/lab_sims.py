"""Simulated lab instruments: a coil axis as an RL circuit, and the Kepco BOP, TDK-Lambda
Genesys, polarity relay and Lake Shore teslameters that drive and watch it.

Each class is a *responder* (``respond(line) -> reply or None``, see
:mod:`mcr_opt.rig.instrument_sims`), usable in-process (``--dry-run``, tests) or behind a
pseudo-terminal (:class:`~mcr_opt.rig.instrument_sims.PtyInstrument`). The supplies drive a
:class:`CoilCircuit`, whose current follows the exact RL response under the supply's
compliance, so read-backs, polarity switches and the teslameter see what a real coil
would do, at real (``time.monotonic``) time.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from .scpi_sim import ScpiSupplySim

# Below this share of the rating a polarity relay may switch (docs/rig.md).
SWITCH_FRACTION = 0.01


class CoilCircuit:
    """One coil axis (L, R) on a supply in current mode with compliance ``V_c``.

    With the output on, the supply drives ``+V_c`` or ``-V_c`` towards its setpoint, so
    ``I(t) = V/R + (I0 - V/R) exp(-t R / L)`` until the setpoint is reached, then holds it
    (an ideal current loop); with the output off the coil discharges through R. With
    ``inductance_H = 0`` the current is the setpoint at once (a dry run's ideal coil).
    ``compliance_V`` is what the supply was told (``VOLT``/``PV``), capped by ``max_V``.

    ``can_sink = False`` (a unipolar supply): the supply cannot drive -V_c; a current
    above the setpoint freewheels (through the freewheel diode across the output) and
    decays as ``exp(-t R / L)`` until it reaches the setpoint, where the supply takes
    over. ``shunt_sees_freewheel = False``: the supply's own read-back (:meth:`shunt_A`)
    does not see that current (it flows outside the shunt), reading 0 while it lasts.
    """

    def __init__(self, inductance_H: float = 0.0, resistance_ohm: float = 1.0, max_V: float = 20.0,
                 clock=time.monotonic, can_sink: bool = True, shunt_sees_freewheel: bool = True):
        self.L = float(inductance_H)
        self.R = float(resistance_ohm)
        self.max_V = float(max_V)
        self.compliance_V = float(max_V)
        self.clock = clock
        self.can_sink = bool(can_sink)
        self.shunt_sees_freewheel = bool(shunt_sees_freewheel)
        self.setpoint = 0.0
        self.driving = False
        self._I = 0.0
        self._t = clock()
        self._lock = threading.Lock()
        self.off_under_current: list[float] = []  # |I| at every output-off with current flowing

    def _freewheeling(self) -> bool:
        """The coil carries more than the supply can hold it to: decaying on its own."""
        if not self.driving:
            return self._I != 0.0
        if self.can_sink:
            return False
        return abs(self._I) > abs(self.setpoint) or self._I * self.setpoint < 0

    def _advance(self) -> None:
        now = self.clock()
        dt, self._t = now - self._t, now
        if dt <= 0:
            return
        if self.L == 0:
            self._I = self.setpoint if self.driving else 0.0
            return
        if self._freewheeling():
            decayed = self._I * math.exp(-dt * self.R / self.L)
            # a decay that reaches the setpoint (same sign) stops there: the supply holds it
            if self.driving and self._I * self.setpoint > 0 and abs(decayed) <= abs(self.setpoint):
                decayed = self.setpoint
            self._I = decayed
            return
        target = self.setpoint
        if self._I == target:
            return
        V = math.copysign(min(self.compliance_V, self.max_V), target - self._I)
        if self.R > 0:
            new = V / self.R + (self._I - V / self.R) * math.exp(-dt * self.R / self.L)
        else:
            new = self._I + V / self.L * dt
        self._I = target if (target - new) * (target - self._I) <= 0 else new

    def set(self, amps: float) -> None:
        with self._lock:
            self._advance()
            self.setpoint = float(amps)

    def output(self, on: bool, rating_A: float) -> None:
        with self._lock:
            self._advance()
            if self.driving and not on and abs(self._I) > SWITCH_FRACTION * rating_A:
                self.off_under_current.append(abs(self._I))
            self.driving = bool(on)

    def current(self) -> float:
        """The current really flowing in the coil."""
        with self._lock:
            self._advance()
            return self._I

    def shunt_A(self) -> float:
        """What the supply's own read-back measures: the coil's current, except a
        freewheeling one its shunt does not see (and nothing with the output off)."""
        with self._lock:
            self._advance()
            if not self.driving:
                return self._I if self.shunt_sees_freewheel else 0.0
            if self._freewheeling() and not self.shunt_sees_freewheel:
                return 0.0
            return self._I


def _number(text: str):
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


class KepcoBopSim(ScpiSupplySim):
    """A Kepco BOP in remote SCPI: current or voltage mode, the voltage limit as protection
    in current mode, an error queue read by ``SYST:ERR?``. ``on_change(name, amps)`` hears
    every change of the current setpoint with the output on (a plant's coil drive)."""

    def __init__(self, name: str = "x", on_change=None, circuit: CoilCircuit | None = None, rating_A: float = 20.0):
        super().__init__(name, on_change)
        self.circuit = circuit or CoilCircuit()
        self.rating_A = rating_A
        self.mode = "VOLT"
        self.queue: list[str] = []

    def _error(self, cmd: str, text: str = '-100,"Command error"') -> None:
        self.errors.append(cmd)
        self.queue.append(text)

    def respond(self, line: str) -> str | None:
        cmd = line.strip()
        if cmd == "*IDN?":
            return f"KEPCO,BOP 20-20,mcr-opt-sim-{self.name},1.0"
        if cmd == "SYST:ERR?":
            return self.queue.pop(0) if self.queue else '0,"No error"'
        if cmd in ("FUNC:MODE CURR", "FUNC:MODE VOLT"):
            self.mode = cmd[-4:]
            return None
        if cmd in ("OUTP ON", "OUTP OFF"):
            self.output_on = cmd == "OUTP ON"
            self.circuit.output(self.output_on, self.rating_A)
            self._changed()
            return None
        if cmd == "MEAS:CURR?":
            return f"{self.circuit.shunt_A():.4f}"
        head, _, arg = cmd.partition(" ")
        value = _number(arg)
        if head in ("CURR", "VOLT") and value is None:
            self._error(cmd, '-104,"Data type error"')
        elif head == "CURR":
            if abs(value) > self.rating_A:
                self._error(cmd, '-222,"Data out of range"')
                return None
            self.current_A = value
            self.circuit.set(value if self.mode == "CURR" else 0.0)
            self._changed()
        elif head == "VOLT":
            self.circuit.compliance_V = abs(value)
        else:
            self._error(cmd)
        return None


class GenesysUnitSim:
    """One TDK-Lambda Genesys unit (GEN language): a unipolar current magnitude."""

    def __init__(self, name: str, circuit: CoilCircuit | None = None, rating_A: float = 20.0, max_V: float = 30.0):
        self.name = name
        self.circuit = circuit or CoilCircuit()
        self.rating_A = rating_A
        self.max_V = max_V
        self.pv, self.ovp, self.foldback = 0.0, max_V * 1.05, True
        self.output_on = False
        self.current_A = 0.0
        self.errors: list[str] = []

    def respond(self, cmd: str) -> str:
        if cmd == "MC?":
            return f"{abs(self.circuit.shunt_A()):.3f}"
        if cmd == "STT?":
            return (f"MV({min(self.pv, self.circuit.R * abs(self.circuit.current())):.3f}),PV({self.pv:.3f}),"
                    f"MC({abs(self.circuit.shunt_A()):.3f}),PC({self.current_A:.3f}),SR(00),FR(00)")
        head, _, arg = cmd.partition(" ")
        value = _number(arg)
        if head in ("PC", "PV", "OVP", "OUT", "FLD") and value is None:
            self.errors.append(cmd)
            return "E01"
        if head == "PC":
            if not 0 <= value <= self.rating_A:
                self.errors.append(cmd)
                return "E04"
            self.current_A = value
            self.circuit.set(value)
            return "OK"
        if head == "PV":
            if not 0 <= value <= self.max_V or value * 1.05 > self.ovp + 1e-9:
                self.errors.append(cmd)
                return "E01"
            self.pv = value
            self.circuit.compliance_V = value
            return "OK"
        if head == "OVP":
            if value < 1.05 * self.pv - 1e-9:
                self.errors.append(cmd)
                return "E04"
            self.ovp = value
            return "OK"
        if head == "FLD" and value in (0, 1):
            self.foldback = bool(value)
            return "OK"
        if head == "OUT" and value in (0, 1):
            self.output_on = bool(value)
            self.circuit.output(self.output_on, self.rating_A)
            return "OK"
        self.errors.append(cmd)
        return "C01"


class GenesysBusSim:
    """A Genesys multi-drop line: ``ADR n`` selects a unit (answers ``OK``), the rest goes
    to the selected unit; a line to an absent or unselected unit is not answered. Lines
    end with "\\r" both ways. Without ``units`` the line has one unit, at whatever
    address is asked first (a dry run's), driving ``circuit``."""

    eol = "\r"

    def __init__(self, name: str = "genesys", units: dict[int, GenesysUnitSim] | None = None,
                 circuit: CoilCircuit | None = None, rating_A: float = 20.0):
        self.name = name
        self.units = units
        self._spare = None if units is not None else GenesysUnitSim(name, circuit, rating_A)
        self.selected: int | None = None
        self.errors: list[str] = []

    @property
    def unit(self) -> GenesysUnitSim:
        """The only (or lowest-addressed) unit: what a one-unit line's state is."""
        return self._spare if self._spare is not None else self.units[min(self.units)]

    # The state a shutdown test reads, as for the other supplies.
    @property
    def circuit(self) -> CoilCircuit:
        return self.unit.circuit

    @property
    def current_A(self) -> float:
        return self.unit.current_A

    @property
    def output_on(self) -> bool:
        return self.unit.output_on

    def respond(self, line: str) -> str | None:
        cmd = line.strip()
        if cmd.startswith("ADR "):
            try:
                address = int(cmd[4:])
            except ValueError:
                self.errors.append(cmd)
                return None
            if self.units is None:
                self.units = {address: self._spare}
                self._spare = None
            self.selected = address if address in self.units else None
            return "OK" if self.selected is not None else None
        if self.selected is None:
            self.errors.append(cmd)
            return None
        return self.units[self.selected].respond(cmd)


class PolarityRelaySim:
    """A ``relay-v1`` polarity relay reversing one unipolar supply's output into its coil.
    Every switch is recorded with the current flowing at that moment (``switches``),
    so a test can prove that none happened under load."""

    def __init__(self, name: str = "x", circuit: CoilCircuit | None = None, rating_A: float = 20.0):
        self.name = name
        self.circuit = circuit or CoilCircuit()
        self.rating_A = rating_A
        self.sign = "+"
        self.switches: list[tuple[float, str, float]] = []  # (time, new sign, |I| flowing)
        self.errors: list[str] = []

    @property
    def under_load(self) -> list[tuple[float, str, float]]:
        return [s for s in self.switches if s[2] >= SWITCH_FRACTION * self.rating_A]

    def signed_current(self) -> float:
        return (1.0 if self.sign == "+" else -1.0) * abs(self.circuit.current())

    def respond(self, line: str) -> str | None:
        cmd = line.strip()
        if cmd == "POL?":
            return self.sign
        if cmd in ("POL +", "POL -"):
            new = cmd[-1]
            if new != self.sign:
                self.switches.append((time.monotonic(), new, abs(self.circuit.current())))
                self.sign = new
            return "OK"
        self.errors.append(cmd)
        return "ERR"


class TeslameterSim:
    """The field at the probe: ``mT_per_A @ I + offset_mT`` (the coil's field at the
    probe's position, coil frame) from the coil currents that really flow
    (``currents()``), plus an injected coil fault (``fault_mT``, coil frame, e.g. a
    shorted turn on one axis) from the moment it is armed, read in the probe's axes
    (``probe_axes``: rows the probe's x, y, z in the coil frame)."""

    def __init__(self, currents, mT_per_A=None, offset_mT=(0.0, 0.0, 0.0), probe_axes=None):
        self.currents = currents
        self.P = np.eye(3) if probe_axes is None else np.asarray(probe_axes, dtype=float)
        self.M = np.eye(3) * 2.0 if mT_per_A is None else np.asarray(mT_per_A, dtype=float)
        self.offset_mT = np.asarray(offset_mT, dtype=float)
        self.fault_mT = np.zeros(3)
        self.fault_from_read: int | None = None
        self.fault_since: float | None = None  # time.monotonic() of the first faulty reading
        self.reads = 0
        self.errors: list[str] = []

    def inject_fault(self, axis: str, mT: float, after_reads: int = 0) -> None:
        """From the ``after_reads``-th reading from now on, the field on ``axis`` is off
        the coil model by ``mT``."""
        self.fault_mT = np.zeros(3)
        self.fault_mT["xyz".index(axis)] = float(mT)
        self.fault_from_read = self.reads + int(after_reads)

    def field_T(self) -> np.ndarray:
        faulty = self.fault_from_read is not None and self.reads >= self.fault_from_read
        self.reads += 1
        if faulty and self.fault_since is None:
            self.fault_since = time.monotonic()
        fault = self.fault_mT if faulty else 0.0
        return self.P @ (self.M @ np.asarray(self.currents(), dtype=float) + self.offset_mT + fault) * 1e-3


class LakeShoreF71Sim(TeslameterSim):
    """A Lake Shore F71 three-axis teslameter: ``UNIT:FIEL TESL``, ``FETC:DC? ALL``."""

    def __init__(self, name: str = "teslameter", currents=lambda: (0.0, 0.0, 0.0), **kw):
        super().__init__(currents, **kw)
        self.name = name
        self.unit = "GAUSS"

    def respond(self, line: str) -> str | None:
        cmd = line.strip()
        if cmd == "*IDN?":
            return "LSCI,F71,mcr-opt-sim,1.0"
        if cmd == "UNIT:FIEL TESL":
            self.unit = "TESLA"
            return None
        if cmd == "FETC:DC? ALL":
            b = self.field_T() * (1.0 if self.unit == "TESLA" else 1e4)
            return ",".join(f"{v:.7e}" for v in b)
        self.errors.append(cmd)
        return None


class LakeShore475Sim(TeslameterSim):
    """A Lake Shore 475 gaussmeter (one axis, ``axis``): ``UNIT 2`` (tesla), ``RDGFIELD?``."""

    def __init__(self, name: str = "teslameter", currents=lambda: (0.0, 0.0, 0.0), axis: str = "z", **kw):
        super().__init__(currents, **kw)
        self.name = name
        self.axis = axis
        self.unit = 1  # gauss

    def respond(self, line: str) -> str | None:
        cmd = line.strip()
        if cmd == "*IDN?":
            return "LSCI,MODEL475,mcr-opt-sim,1.0"
        if cmd == "UNIT 2":
            self.unit = 2
            return None
        if cmd == "RDGFIELD?":
            b = self.field_T()["xyz".index(self.axis)] * (1.0 if self.unit == 2 else 1e4)
            return f"{b:+.5E}"
        self.errors.append(cmd)
        return None


def wire_responders(responders: dict) -> None:
    """Connect in-process responders (a dry run's, by device name) as one rig: each
    polarity relay reverses its axis's supply circuit, and a teslameter sees the
    currents that flow in the three coils."""
    circuits = {}
    for axis in "xyz":
        supply = responders.get(axis)
        circuits[axis] = getattr(supply, "circuit", None)
        relay = responders.get(f"polarity.{axis}")
        if relay is not None and circuits[axis] is not None:
            relay.circuit = circuits[axis]

    def signed(axis):
        relay, supply = responders.get(f"polarity.{axis}"), responders.get(axis)
        if relay is not None:
            return relay.signed_current()
        if circuits[axis] is not None:
            return circuits[axis].current()
        return supply.current_A if getattr(supply, "output_on", False) else 0.0

    meter = responders.get("teslameter")
    if isinstance(meter, TeslameterSim):
        meter.currents = lambda: [signed(a) for a in "xyz"]
