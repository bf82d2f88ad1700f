"""``tdk-genesys``: a TDK-Lambda Genesys supply in its GEN language, unipolar.

Lines end with "\\r" both ways. ``ADR <n>`` selects the unit on the multi-drop line
(RS-232/RS-485 daisy chain, addresses 0-30) and answers ``OK``; then ``PC <A>`` (the
current magnitude, >= 0), ``PV <V>``, ``OUT 1|0``, ``FLD 0``, ``OVP <V>`` each answer
``OK`` (anything else, e.g. ``E04`` for out of range or ``C01`` for an illegal command,
is a fault); ``MC?`` answers the measured current, ``STT?`` the status line
``MV(..),PV(..),MC(..),PC(..),SR(..),FR(..)``. Driven as a current source: foldback off
(``FLD 0``: foldback would trip the output the moment the unit enters constant current,
which is where it always is here), the voltage limit ``PV`` at the coil's compliance,
over-voltage protection ``OVP`` 10 % above it. The sign of the axis comes from a
polarity relay (``relay-v1``, see :mod:`mcr_opt.rig.drive`).

The unit is re-addressed before a command only when another unit was addressed on the
same link last (``link.selected``), so units sharing a line each get their own ``ADR``.
"""

from __future__ import annotations

from ..lab_sims import GenesysBusSim
from ..protocols import Supply, format_current, register, reply_number
from ..transport import BadReply, RigFault

# OVP above PV: the Genesys refuses an OVP below 105 % of PV; 10 % leaves room for the
# voltage the coil's inductance asks for while the current slews.
OVP_FACTOR = 1.10
ADDRESS_RANGE = (0, 30)


@register
class TdkGenesys(Supply):
    protocol = "tdk-genesys"
    bipolar = False
    termination = "\r"
    responder = GenesysBusSim
    needs_electrics = True
    address_range = ADDRESS_RANGE

    @property
    def address(self) -> int:
        return int(self.options["address"])

    def _select(self) -> None:
        if getattr(self.link, "selected", None) == self.address:
            return
        self.link.selected = None  # unknown until the unit has said OK
        reply = self.link.query(f"ADR {self.address}").strip()
        if reply != "OK":
            raise BadReply(f"{self.link.name}: 'ADR {self.address}' answered {reply!r}, expected 'OK'")
        self.link.selected = self.address

    def _query(self, line: str) -> str:
        self._select()
        try:
            return self.link.query(line).strip()
        except RigFault:
            self.link.selected = None  # a lost answer may have left another unit selected
            raise

    def _setting(self, line: str) -> None:
        reply = self._query(line)
        if reply != "OK":
            raise BadReply(f"{self.link.name}: {line!r} answered {reply!r}, expected 'OK'")

    def identify(self) -> str:
        reply = self._query("STT?")
        if not all(f"{key}(" in reply for key in ("MV", "PV", "MC", "PC")) or not reply.isprintable():
            raise BadReply(f"{self.link.name}: STT? answered {reply[:80]!r}, not a Genesys status line")
        return f"Genesys at address {self.address}: {reply}"

    def configure(self, compliance_V: float) -> None:
        self._setting("FLD 0")
        # OVP first: a PV above 1/1.05 of the present OVP would be refused.
        self._setting(f"OVP {compliance_V * OVP_FACTOR:.2f}")
        self._setting(f"PV {compliance_V:.2f}")

    def output(self, on: bool) -> None:
        self._setting("OUT 1" if on else "OUT 0")

    def set_current(self, amps: float) -> None:
        if not amps >= 0:
            raise RigFault(f"{self.link.name}: refusing PC {amps!r}: a unipolar supply takes a magnitude >= 0")
        self._setting(f"PC {format_current(amps)}")

    def read_current(self) -> float:
        """The measured current magnitude (>= 0, a few counts below 0 accepted as 0)."""
        value = reply_number(self.link.name, "MC?", self._query("MC?"))
        return max(value, 0.0)
