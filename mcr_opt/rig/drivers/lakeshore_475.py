"""``lakeshore-475``: a Lake Shore 475 DSP gaussmeter, one axis.

``*IDN?``; ``UNIT 2`` at start (tesla; not answered); ``RDGFIELD?`` answers the field
in tesla. Its single-axis probe measures the probe's ``options.axis`` (x, y or z;
default z), turned by ``[teslameter] probe_axes`` so that every coil axis has a share
of it (the rig file is refused otherwise: a fault on any coil must show).
"""

from __future__ import annotations

import numpy as np

from ...errors import InputError
from ..lab_sims import LakeShore475Sim
from ..protocols import query_identity, register
from ..teslameter import Teslameter, reply_numbers


@register
class LakeShore475(Teslameter):
    protocol = "lakeshore-475"
    option_keys = ("axis",)
    responder = LakeShore475Sim

    @classmethod
    def check_options(cls, options: dict, file, key) -> None:
        if options.get("axis", "z") not in ("x", "y", "z"):
            raise InputError(file, f"{key}.options.axis", f"must be x, y or z, got {options['axis']!r}")

    @classmethod
    def measured_axes(cls, options: dict) -> tuple[int, ...]:
        return ("xyz".index(options.get("axis", "z")),)

    def start(self) -> str:
        reply = query_identity(self.link)
        self.link.send("UNIT 2")
        return reply

    def read_mT(self) -> np.ndarray:
        (value,) = reply_numbers(self.link.name, "RDGFIELD?", self.link.query("RDGFIELD?"), 1)
        out = np.full(3, np.nan)
        out["xyz".index(self.options.get("axis", "z"))] = value * 1e3
        return out
