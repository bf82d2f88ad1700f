"""Simulated instruments: three supplies (generic SCPI, Kepco BOP or TDK-Lambda Genesys
with polarity relays, see :mod:`mcr_opt.rig.lab_sims`), a uStepper, a tracker and a
teslameter, on pseudo-terminals.

A *responder* is a protocol's behaviour alone (``respond(line) -> reply or None``);
``--dry-run`` uses it in-process. A :class:`PtyInstrument` puts a responder behind a
real pseudo-terminal, so the runner talks to it through real pyserial exactly as to
hardware; it records every command with its ``time.monotonic()`` arrival time (the
same clock in every process on Linux) and can be told to fail:

- ``vanish``: close the terminal, as an unplugged USB adapter does;
- ``silent``: keep reading, never answer again (a hung firmware);
- ``garble``: answer one reply with noise;
- ``delay``: answer one reply ``delay_s`` late (a slow instrument, for drift tests).

Used by the tests, ``benchmarks/rig_timing.py`` and ``mcr-opt rig-sim``.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty
from dataclasses import dataclass

import numpy as np

from .scpi_sim import ScpiSupplySim  # noqa: F401 - the instruments of a simulated rig are named here


class UStepperSim:
    """A uStepper S with G-code firmware: counts its position in steps, ``M114`` reports
    it (``A<steps>``). ``on_move(position_steps)`` (optional) is called before the ``OK``
    with where the motor really gets (a plant advances the robot there).

    ``stall_at_steps``: the motor stalls there (a jammed robot, a lost step count): a
    move beyond it acknowledges ``OK`` all the same and ends at the stall, as a real
    firmware's ``OK`` only confirms receipt. ``speed_steps_s``: moves take
    ``|steps| / speed`` after the ``OK`` (None: at once)."""

    def __init__(self, name: str = "inserter", on_move=None, stall_at_steps: int | None = None,
                 speed_steps_s: float | None = None):
        self.name = name
        self.position_steps = 0  # where the motor is commanded to (or stalled at)
        self.stopped = False
        self.errors: list[str] = []
        self.on_move = on_move
        self.stall_at_steps = stall_at_steps
        self.speed_steps_s = speed_steps_s
        self._move = (0.0, 0, 0)  # (time.monotonic() at the OK, from, to)

    def reported(self) -> int:
        t0, start, end = self._move
        if not self.speed_steps_s or start == end:
            return end
        done = (time.monotonic() - t0) * self.speed_steps_s
        return end if done >= abs(end - start) else start + int(np.sign(end - start) * int(done))

    def respond(self, line: str) -> str | None:
        cmd = line.strip()
        if cmd == "M114":
            return f"A{self.reported()}"
        if cmd.startswith("G0 A"):
            try:
                target = self.position_steps + int(cmd[4:])
            except ValueError:
                self.errors.append(cmd)
                return "ERR"
            if self.stall_at_steps is not None:
                target = min(target, self.stall_at_steps)
            self._move = (time.monotonic(), self.reported(), target)
            self.position_steps = target
            self.stopped = False
            if self.on_move is not None:
                self.on_move(self.position_steps)
            return "OK"
        if cmd == "M0":
            self.stopped = True
            return None
        self.errors.append(cmd)
        return "ERR"


class PointsTrackerSim:
    """A ``points-v1`` tracker: answers ``POINTS?`` from a plant's current shape (see
    :class:`Plant`), with seeded Gaussian noise of ``noise_mm`` on every coordinate.
    Without a plant it sees no robot: ``OK 0`` (a dry run gives it a :class:`StraightPlant`)."""

    def __init__(self, name: str = "tracker", plant=None, noise_mm: float = 0.0, seed: int = 0):
        self.name = name
        self.plant = plant
        self.noise_mm = float(noise_mm)
        self.rng = np.random.default_rng(seed)
        self.errors: list[str] = []
        self.answered = 0

    def respond(self, line: str) -> str | None:
        cmd = line.strip()
        if cmd != "POINTS?":
            self.errors.append(cmd)
            return "ERR unknown command"
        pts = np.zeros((0, 3)) if self.plant is None else self.plant.points_base_mm()
        if self.noise_mm and len(pts):
            pts = pts + self.rng.normal(0.0, self.noise_mm, pts.shape)
        self.answered += 1
        return f"OK {len(pts)}" + "".join(f" {x:.4f},{y:.4f},{z:.4f}" for x, y, z in pts)


class Plant:
    """The simulated robot behind a simulated rig: the quasi-static replay
    (:class:`mcr_opt.replay.chain.Replayer`, under a :class:`~mcr_opt.rig_conditions.RigCondition`)
    driven by what the instruments actually received, in the rig's real order: the
    field changes when the currents do (through the coil model ``B_mT = mT_per_A @ I +
    offset_mT``; a supply with its output off drives 0 A), the robot advances when the
    inserter moves. The three supplies of a row change one after the other within a few
    milliseconds; the field is applied once they are all in, at the next move or
    measurement (a real supply's current slews far slower than that anyway). A condition
    with a base pose puts the robot where it says; the tracker still reports in the
    nominal base frame (``design``'s), as a camera calibrated to the nominal insertion point does.
    Thread-safe: each instrument answers from its own thread."""

    def __init__(self, design, coil_mT_per_A, coil_offset_mT, steps_per_mm: float, condition=None,
                 segments_per_link: int = 10):
        from ..replay.chain import Replayer

        self.design = design  # the nominal robot: the tracker reports in its base frame
        # where the robot really sits (a base-pose condition moves it; path and tracker stay)
        self.placed_design, rest = (condition.placed(design) if condition is not None else (design, None))
        self.replayer = Replayer(self.placed_design, segments_per_link, condition=rest)
        self.S = segments_per_link
        self.M = np.asarray(coil_mT_per_A, dtype=float)
        self.offset_mT = np.asarray(coil_offset_mT, dtype=float)
        self.steps_per_mm = float(steps_per_mm)
        self.length_m = design.n_links * design.link_length_m
        self.amps = {"x": 0.0, "y": 0.0, "z": 0.0}
        self.insertion_m = 0.0
        self.field_T = self._field()
        self._applied_T = self.field_T.copy()
        self.frame = None  # the last replay Frame (world points)
        self.frames = []  # one per move: the shape after each row, as the rig left it
        self.errors: list[str] = []
        self._lock = threading.RLock()
        # Called (outside the lock) before a move: a simulated rig waits there until the
        # supplies have handled every command already written to them, so that the
        # threads' scheduling cannot reorder "currents, then advance" (the real order:
        # the runner writes the three CURR lines before the G0).
        self.before_move = None
        self.on_frame = None  # called as on_frame(plant) after every move, e.g. to render a camera frame

    def _field(self) -> np.ndarray:
        amps = np.array([self.amps[a] for a in "xyz"])
        return (self.M @ amps + self.offset_mT) * 1e-3

    def _apply_field(self) -> None:
        """Settle the robot in the field the supplies now drive (at the same insertion)."""
        B = self._field()
        if not np.array_equal(B, self._applied_T):
            self.frame = self.replayer.row(self.insertion_m, B)
            self._applied_T = B

    def current_changed(self, axis: str, amps: float) -> None:
        with self._lock:
            self.amps[axis] = float(amps)

    def moved(self, position_steps: int) -> None:
        if self.before_move is not None:
            self.before_move()
        with self._lock:
            self._apply_field()
            target = position_steps / self.steps_per_mm * 1e-3
            if not 0.0 <= target <= self.length_m + 1e-9:
                self.errors.append(f"moved to {target * 1e3:.3f} mm, outside the robot's 0..{self.length_m * 1e3:g} mm")
                target = min(max(target, 0.0), self.length_m)
            self.frame = self.replayer.row(target, self._applied_T)
            self.insertion_m = target
            self.frames.append(self.frame)
            if self.on_frame is not None:
                self.on_frame(self)

    def points_base_mm(self) -> np.ndarray:
        """The centreline every 1 mm of arc from the insertion point, base frame, mm."""
        from .closed_loop import resample_arcs

        with self._lock:
            self._apply_field()
            if self.frame is None or self.insertion_m <= 0:
                return np.zeros((0, 3))
            R0 = np.asarray(self.design.base_rotation, dtype=float)
            base = (self.frame.points_m - np.asarray(self.design.base_origin_m)) @ R0  # R0^T (p - o)
            return resample_arcs(base, 1e-3, self.insertion_m) * 1e3


class StraightPlant:
    """The robot of a dry run: straight along +z, out as far as the inserter moved it, so
    that a simulated tracker's frames are plausible (``OK 0`` with the robot out is not)."""

    def __init__(self, steps_per_mm: float):
        self.steps_per_mm = float(steps_per_mm)
        self.insertion_mm = 0.0

    def moved(self, position_steps: int) -> None:
        self.insertion_mm = position_steps / self.steps_per_mm

    def points_base_mm(self) -> np.ndarray:
        n = int(np.floor(self.insertion_mm + 1e-6))
        return np.column_stack([np.zeros(n), np.zeros(n), np.arange(1.0, n + 1)])


@dataclass
class Fault:
    """Fail on the ``after+1``-th received command that starts with ``match``."""

    kind: str  # "vanish" | "silent" | "garble" | "delay"
    match: str = ""
    after: int = 0
    delay_s: float = 0.0
    seen: int = 0
    fired: bool = False


class PtyInstrument(threading.Thread):
    """A responder behind a pseudo-terminal; ``path`` is the port to open."""

    def __init__(self, name: str, responder, on_command=None):
        super().__init__(name=f"sim-{name}", daemon=True)
        self.label = name
        self.responder = responder
        self.on_command = on_command  # called as on_command(name, t, line), e.g. to print
        self._master, self._slave = os.openpty()
        # Raw before anyone opens it: no echo, no "\n" -> "\r\n" while pyserial is not
        # yet there to set it (and the slave stays open here, so that the master never
        # reads EIO between two runs).
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self.resource = f"ASRL{self.path}::INSTR"  # the same terminal as a VISA resource
        self._eol = getattr(responder, "eol", "\n").encode("ascii")
        self.received: list[tuple[float, str]] = []
        self.faults: list[Fault] = []
        self.silent = False
        self.vanished_at: float | None = None
        self._vanish_now = threading.Event()
        self._halt = threading.Event()
        self._lock = threading.Lock()
        self._busy = False  # inside the handling of one command

    # -- control (any thread)
    def inject(self, kind: str, match: str = "", after: int = 0, delay_s: float = 0.0) -> None:
        """Arm a fault: on the ``after+1``-th command starting with ``match``."""
        if kind not in ("vanish", "silent", "garble", "delay"):
            raise ValueError(f"unknown fault {kind!r}")
        self.faults.append(Fault(kind, match, after, delay_s))

    def vanish(self) -> None:
        """Close the terminal now (within one poll, 5 ms)."""
        self._vanish_now.set()

    def stop(self) -> None:
        self._halt.set()
        if self.is_alive():
            self.join(timeout=2)
        self._close()

    def idle(self) -> bool:
        """Nothing received that is not handled yet (no byte waiting, no command in hand)."""
        if self._busy or self.vanished_at is not None:
            return self.vanished_at is not None
        try:
            ready, _, _ = select.select([self._master], [], [], 0)
        except (OSError, ValueError):
            return True
        return not ready and not self._busy

    def commands(self) -> list[str]:
        """Every line received so far, in order."""
        with self._lock:
            return [line for _, line in self.received]

    def times(self, prefix: str = "") -> list[float]:
        """Arrival times of the commands starting with ``prefix``."""
        with self._lock:
            return [t for t, line in self.received if line.startswith(prefix)]

    # -- the instrument's thread
    def run(self) -> None:
        buf = b""
        while not self._halt.is_set():
            if self._vanish_now.is_set():
                self._close()
                return
            try:
                ready, _, _ = select.select([self._master], [], [], 0.005)
                if not ready:
                    continue
                # busy before the bytes leave the terminal: idle() must never see them
                # neither waiting nor in hand (a move would then outrun a current)
                self._busy = True
                data = os.read(self._master, 4096)
            except OSError:
                self._busy = False
                return  # closed under us
            try:
                buf += data
                while self._eol in buf:
                    raw, buf = buf.split(self._eol, 1)
                    if not self._handle(raw.decode("ascii", "replace").rstrip("\r")):
                        return
            finally:
                self._busy = False

    def _handle(self, line: str) -> bool:
        t = time.monotonic()
        with self._lock:
            self.received.append((t, line))
        if self.on_command:
            self.on_command(self.label, t, line)
        garble, delay_s = False, 0.0
        for fault in self.faults:
            if fault.fired or not line.startswith(fault.match):
                continue
            fault.seen += 1
            if fault.seen > fault.after:
                fault.fired = True
                if fault.kind == "vanish":
                    self._close()
                    return False
                if fault.kind == "silent":
                    self.silent = True
                garble = garble or fault.kind == "garble"
                delay_s += fault.delay_s if fault.kind == "delay" else 0.0
        reply = self.responder.respond(line)
        if reply is None or self.silent:
            return True
        if garble:
            reply = "\x15#" + reply[::-1] + "?"
        if delay_s:
            time.sleep(delay_s)
        try:
            os.write(self._master, reply.encode("ascii", "replace") + self._eol)
        except OSError:
            return False
        return True

    def _close(self) -> None:
        with self._lock:
            if self.vanished_at is None:
                self.vanished_at = time.monotonic()
                for fd in (self._master, self._slave):
                    try:
                        os.close(fd)
                    except OSError:
                        pass


# Coil electrics of a simulated rig with a lab driver (per axis): a Helmholtz pair of
# tens of turns, on a 20 V supply.
SIM_ELECTRICS = {"inductance_mH": 12.0, "resistance_ohm": 1.5, "compliance_V": 20.0}
# A one-axis probe turned so that each coil axis has a third of its measured axis: rows
# the probe's x, y, z in the coil frame, its z along (1, 1, 1) / sqrt 3.
TILTED_PROBE_AXES = (np.array([[1.0, -1.0, 0.0], [1.0, 1.0, -2.0], [1.0, 1.0, 1.0]])
                     / np.array([[np.sqrt(2.0)], [np.sqrt(6.0)], [np.sqrt(3.0)]]))
SUPPLY_KINDS = ("scpi", "kepco-bop", "tdk-genesys")
TESLAMETER_KINDS = ("lakeshore-f71", "lakeshore-475")
GENESYS_ADDRESS = {"x": 1, "y": 2, "z": 3}


class SimulatedRig:
    """Three simulated supplies (x, y, z) and a uStepper, each on its own pty; with
    a ``plant`` (:class:`Plant`) also a ``points-v1`` tracker that sees it, and the
    supplies and inserter drive it. Without a plant, ``tracker=True`` adds a tracker
    that sees nothing (``OK 0``).

    ``supply``: ``scpi`` (ideal, the default), ``kepco-bop`` or ``tdk-genesys`` (each axis
    an RL :class:`~mcr_opt.rig.lab_sims.CoilCircuit` of ``electrics``; the Genesys units
    at addresses 1, 2, 3, each with a ``relay-v1`` polarity relay, ``relays``).
    ``teslameter``: ``lakeshore-f71`` or ``lakeshore-475`` (z axis), seeing the coil
    currents through 2 mT/A (the written rig file's coil)."""

    def __init__(self, on_command=None, plant=None, tracker=False, tracker_noise_mm: float = 0.2,
                 tracker_seed: int = 0, supply: str = "scpi", electrics: dict | None = None,
                 teslameter: str | None = None, rating_A: float = 15.0, true_coil=None, camera=None,
                 shunt_sees_freewheel: bool = False, probe_axes=None, inserter_stall_at_steps: int | None = None):
        """``camera``: a simulated camera (:class:`mcr_opt.camera.rigsim.CameraSim`) that
        renders the plant into frames; it replaces the points-v1 tracker.
        The Genesys units cannot sink (a lowered current decays with L/R) and, unless
        ``shunt_sees_freewheel``, their read-back does not see the freewheeling current;
        the Kepco BOPs sink. ``probe_axes``: the teslameter probe's axes (default: the
        coil's for the F71, :data:`TILTED_PROBE_AXES` for the one-axis 475).
        ``inserter_stall_at_steps``: the inserter's motor stalls there."""
        from .lab_sims import (CoilCircuit, GenesysBusSim, GenesysUnitSim, KepcoBopSim, LakeShore475Sim,
                               LakeShoreF71Sim, PolarityRelaySim)

        if supply not in SUPPLY_KINDS:
            raise ValueError(f"supply must be one of {SUPPLY_KINDS}, got {supply!r}")
        if teslameter is not None and teslameter not in TESLAMETER_KINDS:
            raise ValueError(f"teslameter must be one of {TESLAMETER_KINDS}, got {teslameter!r}")
        self.camera = camera
        on_change = plant.current_changed if plant is not None else None
        on_move = plant.moved if plant is not None else None
        self.plant = plant
        self.supply_kind = supply
        self.electrics = dict(SIM_ELECTRICS if electrics is None else electrics) if supply != "scpi" or electrics \
            else None
        e = self.electrics or {}
        # The supplies' own voltage ceiling, above the compliance the runner asks for.
        sinks = supply != "tdk-genesys"
        self.circuits = {a: CoilCircuit(e.get("inductance_mH", 0.0) * 1e-3, e.get("resistance_ohm", 1.0),
                                        2 * e.get("compliance_V", 20.0), can_sink=sinks,
                                        shunt_sees_freewheel=shunt_sees_freewheel) for a in "xyz"}
        self.relays: dict[str, PtyInstrument] = {}
        if supply == "scpi":
            sims = {a: ScpiSupplySim(a, on_change) for a in "xyz"}
        elif supply == "kepco-bop":
            sims = {a: KepcoBopSim(a, on_change, self.circuits[a], rating_A=20.0) for a in "xyz"}
        else:
            sims = {a: GenesysBusSim(a, {GENESYS_ADDRESS[a]: GenesysUnitSim(a, self.circuits[a], rating_A=20.0)})
                    for a in "xyz"}
            self.relays = {a: PtyInstrument(f"polarity.{a}", PolarityRelaySim(a, self.circuits[a], rating_A),
                                            on_command) for a in "xyz"}
        self.rating_A = rating_A
        self.supplies = {axis: PtyInstrument(axis, sims[axis], on_command) for axis in ("x", "y", "z")}
        self.teslameter = None
        self.teslameter_kind = teslameter
        if teslameter is not None:
            # ``true_coil`` (mT_per_A, offset_mT): the coil the probe really sees (default: the
            # rig file's 2 mT/A), e.g. for coil-fit --measure to find.
            coil = {} if true_coil is None else {"mT_per_A": true_coil[0], "offset_mT": true_coil[1]}
            if probe_axes is None:
                probe_axes = np.eye(3) if teslameter == "lakeshore-f71" else TILTED_PROBE_AXES
            self.probe_axes = np.asarray(probe_axes, dtype=float)
            meter = (LakeShoreF71Sim if teslameter == "lakeshore-f71" else LakeShore475Sim)(
                "teslameter", self.coil_currents, probe_axes=self.probe_axes, **coil)
            self.teslameter = PtyInstrument("teslameter", meter, on_command)
        self.inserter = PtyInstrument("inserter", UStepperSim(on_move=on_move, stall_at_steps=inserter_stall_at_steps),
                                      on_command)
        if plant is not None:
            plant.before_move = self._supplies_drained
        self.tracker = None
        if camera is not None:
            camera.attach(plant)
        elif plant is not None or tracker:
            self.tracker = PtyInstrument("tracker", PointsTrackerSim("tracker", plant, tracker_noise_mm,
                                                                     tracker_seed), on_command)

    def _supplies_drained(self, timeout_s: float = 0.2) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and not all(inst.idle() for inst in self.supplies.values()):
            time.sleep(0.0005)

    def coil_currents(self) -> list[float]:
        """The signed currents flowing in the three coils now."""
        out = []
        for a in "xyz":
            if a in self.relays:
                out.append(self.relays[a].responder.signed_current())
            elif self.supply_kind == "scpi":
                sim = self.supplies[a].responder
                out.append(sim.current_A if sim.output_on else 0.0)
            else:
                out.append(self.circuits[a].current())
        return out

    @property
    def instruments(self) -> dict[str, PtyInstrument]:
        out = {**self.supplies, "inserter": self.inserter}
        if self.tracker is not None:
            out["tracker"] = self.tracker
        out.update({f"polarity.{a}": inst for a, inst in self.relays.items()})
        if self.teslameter is not None:
            out["teslameter"] = self.teslameter
        return out

    def start(self) -> "SimulatedRig":
        for inst in self.instruments.values():
            inst.start()
        return self

    def stop(self) -> None:
        for inst in self.instruments.values():
            inst.stop()

    def settle(self, quiet_s: float = 0.05, timeout_s: float = 2.0) -> None:
        """Wait until no instrument has received anything for ``quiet_s`` (the writes of a
        run that has returned may still be in the terminals' buffers)."""
        end = time.monotonic() + timeout_s
        count, since = -1, time.monotonic()
        while time.monotonic() < end:
            now_count = sum(len(inst.received) for inst in self.instruments.values())
            if now_count != count:
                count, since = now_count, time.monotonic()
            elif time.monotonic() - since >= quiet_s:
                return
            time.sleep(0.005)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def rig_toml(self, *, mT_per_A=None, offset_mT=(0.0, 0.0, 0.0), max_current_A=15.0,
                 max_field_mT=30.0, steps_per_mm=200, rate_hz=2.0, reply_timeout_s=1.0,
                 readback=False, readback_tolerance_A=None, tracker_keys=None, visa=False,
                 tolerance_mT=1.0, timing_keys=None) -> str:
        """A ready rig file naming this rig's ports (inline coil, default 2 mT/A), or with
        ``visa`` the same terminals as VISA resources (``ASRL/dev/pts/N::INSTR``);
        ``tracker_keys``: more keys of the ``[tracker]`` table (docs/closed_loop.md)."""
        from ..fileio import toml_value

        matrix = np.eye(3) * 2.0 if mT_per_A is None else np.asarray(mT_per_A, float)
        lines = ["# simulated rig written by mcr-opt rig-sim; ports live while it runs",
                 "[coil]",
                 f"mT_per_A = {toml_value(matrix)}",
                 f"offset_mT = {toml_value(list(offset_mT))}",
                 f"max_current_A = {toml_value(max_current_A)}",
                 f"max_field_mT = {toml_value(max_field_mT)}"]
        def where(inst):
            return f"resource = {toml_value(inst.resource)}" if visa else f"port = {toml_value(inst.path)}"

        if self.electrics is not None:
            lines += ["", "[coil.electrics]"] + [f"{k} = {toml_value(v)}" for k, v in self.electrics.items()]
        for axis, inst in self.supplies.items():
            lines += ["", f"[supplies.{axis}]", where(inst), "baudrate = 9600",
                      f"protocol = {toml_value(self.supply_kind)}"]
            if self.supply_kind == "tdk-genesys":
                lines.append(f"address = {GENESYS_ADDRESS[axis]}")
        for axis, inst in self.relays.items():
            lines += ["", f"[polarity.{axis}]", where(inst), 'protocol = "relay-v1"']
        if self.teslameter is not None:
            lines += ["", "[teslameter]", where(self.teslameter), f"protocol = {toml_value(self.teslameter_kind)}",
                      "position_mm = [0.0, 0.0, 0.0]", f"tolerance_mT = {toml_value(tolerance_mT)}",
                      f"probe_axes = {toml_value(self.probe_axes)}"]
        lines += ["", "[inserter]", where(self.inserter), "baudrate = 115200",
                  'protocol = "ustepper-gcode"', f"steps_per_mm = {toml_value(steps_per_mm)}",
                  "", "[timing]", f"rate_hz = {toml_value(rate_hz)}",
                  f"reply_timeout_s = {toml_value(reply_timeout_s)}"]
        lines += [f"{k} = {toml_value(v)}" for k, v in (timing_keys or {}).items()]
        if self.tracker is not None:
            lines += ["", "[tracker]", where(self.tracker), "baudrate = 115200",
                      'protocol = "points-v1"']
            lines += [f"{k} = {toml_value(v)}" for k, v in (tracker_keys or {}).items()]
        if self.camera is not None:
            lines += ["", *self.camera.rig_lines(tracker_keys)]
        if readback or readback_tolerance_A is not None:
            lines += ["", "[readback]", f"enabled = {'true' if readback else 'false'}"]
            if readback_tolerance_A is not None:
                lines.append(f"tolerance_A = {toml_value(readback_tolerance_A)}")
        return "\n".join(lines) + "\n"
