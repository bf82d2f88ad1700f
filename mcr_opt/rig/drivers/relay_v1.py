"""``relay-v1``: the polarity relay of one unipolar axis (docs/rig.md, "Polarity relays").

``POL +`` / ``POL -`` answer ``OK``; ``POL?`` answers ``+`` or ``-``. When it may switch
(only at a read-back below 1 % of the rating, never under load) is the drive's
decision (:class:`mcr_opt.rig.drive.CoilDrive`); the protocol only says and checks.
"""

from __future__ import annotations

from ..drive import PolarityRelay
from ..lab_sims import PolarityRelaySim
from ..protocols import register
from ..transport import BadReply


@register
class RelayV1(PolarityRelay):
    protocol = "relay-v1"
    responder = PolarityRelaySim

    def switch(self, sign: str) -> None:
        if sign not in ("+", "-"):
            raise ValueError(f"polarity must be '+' or '-', got {sign!r}")
        reply = self.link.query(f"POL {sign}").strip()
        if reply != "OK":
            raise BadReply(f"{self.link.name}: 'POL {sign}' answered {reply!r}, expected 'OK'")

    def read(self) -> str:
        reply = self.link.query("POL?").strip()
        if reply not in ("+", "-"):
            raise BadReply(f"{self.link.name}: POL? answered {reply!r}, expected '+' or '-'")
        return reply
