"""The simulated generic SCPI supply (``scpi``), the base of the lab supplies' simulators
(:mod:`.lab_sims`) and one of :class:`~mcr_opt.rig.instrument_sims.SimulatedRig`'s instruments."""

from __future__ import annotations


class ScpiSupplySim:
    """A bipolar SCPI supply: remembers its current setting and output state.
    ``on_change(name, amps_flowing)`` (optional) hears every change of the current that
    flows (the setpoint with the output on, else 0): a simulated plant's coil drive."""

    def __init__(self, name: str = "x", on_change=None):
        self.name = name
        self.current_A = 0.0
        self.output_on = False
        self.errors: list[str] = []  # commands it did not understand
        self.on_change = on_change

    def _changed(self) -> None:
        if self.on_change is not None:
            self.on_change(self.name, self.current_A if self.output_on else 0.0)

    def respond(self, line: str) -> str | None:
        cmd = line.strip()
        if cmd == "*IDN?":
            return f"mcr-opt,simulated-supply-{self.name},0,1.0"
        if cmd in ("OUTP ON", "OUTP OFF"):
            self.output_on = cmd == "OUTP ON"
            self._changed()
            return None
        if cmd.startswith("CURR "):
            try:
                self.current_A = float(cmd[5:])
            except ValueError:
                self.errors.append(cmd)
            self._changed()
            return None
        if cmd == "MEAS:CURR?":
            # The current flows only with the output on.
            return f"{self.current_A if self.output_on else 0.0:.4f}"
        self.errors.append(cmd)  # a real SCPI supply queues an error and stays silent
        return None
