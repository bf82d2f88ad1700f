"""``lakeshore-f71``: a Lake Shore F71 three-axis teslameter in SCPI.

``*IDN?``; ``UNIT:FIEL TESL`` at start (not answered); ``FETC:DC? ALL`` answers
``bx,by,bz`` in tesla, the probe's axes being the coil frame's (mount it so).
"""

from __future__ import annotations

import numpy as np

from ..lab_sims import LakeShoreF71Sim
from ..protocols import query_identity, register
from ..teslameter import Teslameter, reply_numbers


@register
class LakeShoreF71(Teslameter):
    protocol = "lakeshore-f71"
    responder = LakeShoreF71Sim

    def start(self) -> str:
        reply = query_identity(self.link)
        self.link.send("UNIT:FIEL TESL")
        return reply

    def read_mT(self) -> np.ndarray:
        return np.array(reply_numbers(self.link.name, "FETC:DC? ALL", self.link.query("FETC:DC? ALL"), 3)) * 1e3
