"""``kepco-bop``: a Kepco BOP bipolar operational power supply in remote SCPI.

Commands (docs/rig.md, "Supply drivers"): ``*IDN?``; ``FUNC:MODE CURR``; ``VOLT <V>`` (in
current mode the voltage protection limit, sent again after every ``FUNC:MODE``);
``CURR <A>`` (signed); ``OUTP ON|OFF``; ``MEAS:CURR?``; ``SYST:ERR?`` answers
``<code>,"<text>"`` (``0,"No error"`` when clean) and is read after every setting, so a
refused setting is a fault at once instead of a silent wrong current.
"""

from __future__ import annotations

from ...errors import InputError
from ...fileio import check_number
from ..lab_sims import KepcoBopSim
from ..protocols import Supply, format_current, query_identity, register, reply_number
from ..transport import BadReply

_LIMIT_KEYS = ("positive_limit_A", "negative_limit_A")


@register
class KepcoBop(Supply):
    protocol = "kepco-bop"
    option_keys = _LIMIT_KEYS
    responder = KepcoBopSim
    needs_electrics = True

    @classmethod
    def check_options(cls, options, rating_A, file, key):
        """``positive_limit_A`` / ``negative_limit_A`` (magnitudes, each <= the rating):
        the current limits per sign, for a coil or supply that may take less one way."""
        limits = []
        for name in _LIMIT_KEYS:
            value = options.get(name, rating_A)
            value = check_number(value, file, f"{key}.options.{name}", min=0, min_exclusive=True)
            if value > rating_A:
                raise InputError(file, f"{key}.options.{name}", f"{value:g} A is beyond max_current_A {rating_A:g}")
            limits.append(value)
        return -limits[1], limits[0]

    def _setting(self, line: str) -> None:
        self.link.send(line)
        reply = self.link.query("SYST:ERR?").strip()
        code, _, text = reply.partition(",")
        try:
            number = int(code)
        except ValueError:
            raise BadReply(f"{self.link.name}: SYST:ERR? after {line!r} answered {reply!r}") from None
        if number != 0:
            raise BadReply(f"{self.link.name}: {line!r} refused: {reply}")

    def identify(self) -> str:
        return query_identity(self.link)

    def configure(self, compliance_V: float) -> None:
        self._setting("FUNC:MODE CURR")
        self._setting(f"VOLT {compliance_V:.4f}")  # the protection limit: after every mode change

    def output(self, on: bool) -> None:
        self._setting("OUTP ON" if on else "OUTP OFF")

    def set_current(self, amps: float) -> None:
        self._setting(f"CURR {format_current(amps)}")

    def read_current(self) -> float:
        return reply_number(self.link.name, "MEAS:CURR?", self.link.query("MEAS:CURR?"))
