"""Instrument protocols: what to send and what an answer must look like.

A protocol class turns the run loop's few verbs (identify, output on/off, set a
current, read it back; move, stop) into lines on a link (see
:mod:`mcr_opt.rig.transport`) and checks every reply, raising
:class:`~mcr_opt.rig.transport.BadReply` for anything unexpected. It never sleeps or
retries: timing and safety belong to the run loop.

Adding a protocol (for example the Dexing DXKDP supplies of the paper)::

    from mcr_opt.rig.protocols import Supply, register

    @register
    class DxkdpSupply(Supply):
        protocol = "dxkdp"                # the name a rig file uses
        option_keys = ("address",)        # keys allowed in [supplies.x.options]
        def identify(self):  return self.link.query(f"#{self.options['address']} ID?")
        def output(self, on): self.link.send(...)
        def set_current(self, amps): self.link.send(...)
        def read_current(self): return float(self.link.query(...))

and name it in the rig file as ``protocol = "mylab.dxkdp:DxkdpSupply"`` (imported on
reading), or import the module yourself before calling the runner and use
``protocol = "dxkdp"``. Set ``responder`` to a simulated instrument class
(see :mod:`mcr_opt.rig.instrument_sims`) to make ``--dry-run`` work with it.
"""

from __future__ import annotations

import importlib
import math
from abc import ABC, abstractmethod

from ..errors import InputError
from .instrument_sims import PointsTrackerSim, ScpiSupplySim, UStepperSim
from .transport import BadReply


class Instrument(ABC):
    """Common part of all protocols: a link, the rig file's options, a registry name."""

    protocol = ""  # the name a rig file uses; set by every concrete subclass
    option_keys: tuple[str, ...] = ()  # keys this protocol accepts in its `options` table
    responder = None  # simulated-instrument class answering for --dry-run (optional)
    termination = "\n"  # the line end of the protocol, both ways

    def __init__(self, link, options: dict | None = None):
        self.link = link
        self.options = dict(options or {})


class Supply(Instrument):
    """One DC supply driving one coil axis: bipolar (a signed current), or unipolar
    (``bipolar = False``: a magnitude >= 0; the sign comes from a polarity relay, see
    :mod:`mcr_opt.rig.drive`)."""

    bipolar = True

    @classmethod
    def check_options(cls, options: dict, rating_A: float, file, key) -> tuple[float, float]:
        """Check the rig file's options against the rating; return the (lowest, highest)
        signed current this supply may be sent (default: +-rating)."""
        return -rating_A, rating_A

    def configure(self, compliance_V: float) -> None:
        """Put the supply in current drive with ``compliance_V`` as its voltage limit,
        before the output goes on (default: nothing; the generic ``scpi`` has no such command)."""

    @abstractmethod
    def identify(self) -> str:
        """Ask the supply who it is; return the answer (a dead link raises)."""

    @abstractmethod
    def output(self, on: bool) -> None:
        """Switch the output on or off."""

    @abstractmethod
    def set_current(self, amps: float) -> None:
        """Set the signed current (already checked against the limits by the caller)."""

    def zero(self) -> None:
        """Set zero current (the first step of every shutdown)."""
        self.set_current(0.0)

    @abstractmethod
    def read_current(self) -> float:
        """Measure the output current in A."""


class Inserter(Instrument):
    """The stepper that pushes the robot out of its sleeve."""

    @abstractmethod
    def probe(self) -> None:
        """Check, before any current flows, that the inserter answers."""

    @abstractmethod
    def move(self, steps: int) -> None:
        """Move by a signed number of motor steps; return when the inserter acknowledged."""

    @abstractmethod
    def stop(self) -> None:
        """Stop any motion (last step of every shutdown)."""

    def position(self) -> int | None:
        """The position the inserter reports, in steps (None: this protocol cannot say;
        the runner then takes an acknowledged move as done)."""
        return None


class Tracker(Instrument):
    """A shape tracker (camera or EM): the robot's centreline in the base frame."""

    @abstractmethod
    def read_points(self):
        """One measurement: ``(points, None)`` with points an (n, 3) array in mm (base
        frame, every 1 mm of arc from the insertion point), or ``(None, reason)`` when
        the tracker says it cannot see the robot. Anything else raises BadReply."""


SUPPLY_PROTOCOLS: dict[str, type[Supply]] = {}
INSERTER_PROTOCOLS: dict[str, type[Inserter]] = {}
TRACKER_PROTOCOLS: dict[str, type[Tracker]] = {}


# Each kind of instrument (a base class) with its registry; more kinds (polarity relays,
# teslameters) add themselves with add_kind.
_KINDS: list[tuple[type, dict]] = [(Supply, SUPPLY_PROTOCOLS), (Inserter, INSERTER_PROTOCOLS),
                                   (Tracker, TRACKER_PROTOCOLS)]


def add_kind(base: type, table: dict) -> None:
    """Make ``base``'s subclasses registrable (into ``table``) with :func:`register`."""
    _KINDS.append((base, table))


def _table(kind: type) -> dict:
    for base, table in _KINDS:
        if issubclass(kind, base):
            return table
    raise ValueError(f"{kind.__name__} is not a {', '.join(b.__name__ for b, _ in _KINDS)}")


def register(cls):
    """Class decorator: make a Supply, Inserter or Tracker subclass known by its ``protocol`` name."""
    if not cls.protocol:
        raise ValueError(f"{cls.__name__}.protocol must name the protocol")
    _table(cls)[cls.protocol] = cls
    return cls


def protocol_class(kind: type, name: str, file, key):
    """The class for ``name``: a registered name or an importable ``module:Class``."""
    table = _table(kind)
    if name in table:
        return table[name]
    if ":" in name:
        module_name, _, attr = name.partition(":")
        try:
            cls = getattr(importlib.import_module(module_name), attr)
        except (ImportError, AttributeError) as exc:
            raise InputError(file, key, f"cannot load protocol class {name!r}: {exc}") from None
        if not (isinstance(cls, type) and issubclass(cls, kind)):
            raise InputError(file, key, f"{name!r} is not a {kind.__name__} subclass")
        return cls
    raise InputError(file, key, f"unknown protocol {name!r}; known: {', '.join(sorted(table))} "
                                "(or module:Class)")


def query_identity(link, command: str = "*IDN?") -> str:
    """Ask an instrument who it is: one printable, non-empty line, or BadReply."""
    reply = link.query(command).strip()
    if not reply or not reply.isprintable():
        raise BadReply(f"{link.name}: bad {command} reply {reply!r}")
    return reply


def reply_number(link_name: str, command: str, reply: str) -> float:
    """The one finite number ``command`` was answered with, or BadReply naming both."""
    try:
        value = float(reply)
    except ValueError:
        raise BadReply(f"{link_name}: {command} answered {reply!r}, not a number") from None
    if not math.isfinite(value):
        raise BadReply(f"{link_name}: {command} answered {reply!r}")
    return value


def format_current(amps: float) -> str:
    """Current with 0.1 mA resolution, never "-0.0000"."""
    text = f"{amps:.4f}"
    return "0.0000" if text == "-0.0000" else text


@register
class ScpiSupply(Supply):
    """SCPI bipolar supply (docs/file-formats.md): only queries are answered, one line each."""

    protocol = "scpi"
    responder = ScpiSupplySim

    def identify(self) -> str:
        return query_identity(self.link)

    def output(self, on: bool) -> None:
        self.link.send("OUTP ON" if on else "OUTP OFF")

    def set_current(self, amps: float) -> None:
        self.link.send(f"CURR {format_current(amps)}")

    def zero(self) -> None:
        self.link.send("CURR 0")

    def read_current(self) -> float:
        return reply_number(self.link.name, "MEAS:CURR?", self.link.query("MEAS:CURR?"))


@register
class UStepperGcode(Inserter):
    """uStepper S with G-code firmware: ``G0 A<steps>`` answers ``OK`` (the command is
    received, the move is not yet made); ``M114`` answers the position ``A<steps>``;
    ``M0`` stops."""

    protocol = "ustepper-gcode"
    responder = UStepperSim

    def probe(self) -> None:
        self.move(0)  # a zero move: the protocol's only answered command, and harmless

    def move(self, steps: int) -> None:
        command = f"G0 A{int(steps)}"
        reply = self.link.query(command)
        if reply.strip() != "OK":
            raise BadReply(f"{self.link.name}: {command!r} answered {reply!r}, expected 'OK'")

    def stop(self) -> None:
        self.link.send("M0")

    def position(self) -> int:
        reply = self.link.query("M114").strip()
        if not (reply.startswith("A") and reply[1:].lstrip("-").isdigit()):
            raise BadReply(f"{self.link.name}: 'M114' answered {reply[:80]!r}, expected 'A<steps>'")
        return int(reply[1:])


# A centreline longer than this is not a 5-link robot at 1 mm (nor any robot of ours): a
# garbled count must not make the runner parse megabytes.
MAX_TRACKER_POINTS = 2000


@register
class PointsV1Tracker(Tracker):
    """``points-v1`` (docs/file-formats.md): ``POINTS?`` answers ``OK <n> x,y,z ...`` (mm, base
    frame, n points every 1 mm of arc from the insertion point) or ``ERR <reason>``."""

    protocol = "points-v1"
    responder = PointsTrackerSim

    def read_points(self):
        reply = self.link.query("POINTS?").strip()
        if reply.startswith("ERR"):
            return None, reply[3:].strip() or "no reason given"
        parts = reply.split()
        if len(parts) < 2 or parts[0] != "OK":
            raise BadReply(f"{self.link.name}: POINTS? answered {reply[:80]!r}, expected 'OK <n> ...' or 'ERR ...'")
        try:
            n = int(parts[1])
        except ValueError:
            raise BadReply(f"{self.link.name}: POINTS? count {parts[1]!r} is not an integer") from None
        if not 0 <= n <= MAX_TRACKER_POINTS or len(parts) != n + 2:
            raise BadReply(f"{self.link.name}: POINTS? announced {parts[1]} points and sent {len(parts) - 2}")
        try:
            pts = [[float(v) for v in p.split(",")] for p in parts[2:]]
        except ValueError:
            raise BadReply(f"{self.link.name}: POINTS? sent a point that is not x,y,z numbers") from None
        if any(len(p) != 3 for p in pts) or not all(math.isfinite(v) for p in pts for v in p):
            raise BadReply(f"{self.link.name}: POINTS? sent a point that is not three finite numbers")
        import numpy as np

        return np.array(pts, dtype=float).reshape(-1, 3), None

