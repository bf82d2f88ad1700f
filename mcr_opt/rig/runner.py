"""The schedule loop: open, identify, switch on, stream rows on absolute deadlines, and
always - on a normal end, a fault, a failed log write, a row more than one period late,
or any catchable signal that would end or suspend the process - zero and switch off.

Command stream of a run (docs/rig.md has an example):

1. open every port; ``*IDN?`` each supply; probe the inserter with ``G0 A0`` (its one
   answered command), so that a dead link is found before any current flows;
2. each supply ``CURR 0`` then ``OUTP ON`` (a supply may remember an old setpoint);
3. row r at ``t0 + r / rate_hz``: ``CURR`` to x, y, z; ``MEAS:CURR?`` each if read-back
   is on; then ``G0 A<steps>`` (also for 0 steps: it proves the inserter alive);
4. one period after the last row, and at once on any fault: ``CURR 0``, ``OUTP OFF``
   to each supply, then ``M0`` to the inserter; every command in its own try, so
   that one dead device never keeps the others on.
"""

from __future__ import annotations

import contextlib
import json
import signal
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .config import AXES, RigConfig, Row, check_currents, check_field
from .readings import MissingReadings, TrackerReadings
from .drive import CoilDrive
from .drive import attempt as _attempt
from .transport import BadReply, DryLink, LinkFactory, RigFault, Stopped


@dataclass
class Outcome:
    """How a run ended; ``exit_code`` is what ``mcr-opt run`` returns."""

    status: str = "fault"  # "completed" | "fault" | "stopped"
    reason: str = ""
    rows_done: int = 0
    row_in_progress: int | None = None
    exit_code: int = 1
    shutdown: dict = field(default_factory=dict)  # device -> "ok" or what failed
    idn: dict = field(default_factory=dict)
    log_error: str | None = None  # why the run log is incomplete (None: every line written)
    closed_loop: dict | None = None  # closed-loop runs: rows really closed loop, open ones by kind


class FrameRefused(RigFault):
    """A tracker frame the closed loop judged not to be the robot (frozen, mirrored, a
    fold-back or a bend it cannot make): the run stops before the row goes out."""


class LogFailed(RigFault):
    """The run log could not be written (full disk, lost mount, unwritable file): the
    run must not go on without a record, so it stops like any other rig fault."""


class RunLog:
    """JSON Lines run log: appended, one event a line, flushed as it is written.

    A write that fails raises :class:`LogFailed` (the run stops and zeroes the coils);
    after the first failure the log is ``broken`` and later writes are not attempted,
    so the shutdown is never delayed by a dead file system.
    """

    def __init__(self, path):
        self.path = str(path)
        self.broken: str | None = None
        self._fh = open(path, "a", encoding="utf-8")

    def write(self, event: str, **fields) -> None:
        if self.broken:
            raise LogFailed(f"run log {self.path}: not written since an earlier failure ({self.broken})")
        line = _json_line({"event": event, **fields})
        try:
            self._fh.write(line)
            self._fh.flush()  # to the OS: a killed run keeps every row written so far
        except (OSError, ValueError) as exc:  # ValueError: the file was closed under us
            self.broken = getattr(exc, "strerror", None) or str(exc)
            raise LogFailed(f"run log {self.path}: writing the {event!r} line failed: {self.broken}") from None

    def close(self) -> None:
        try:
            self._fh.close()
        except OSError as exc:  # the buffered tail could not be written: already reported
            self.broken = self.broken or (exc.strerror or str(exc))


def _json_line(obj) -> str:
    """One valid JSON line: a value that is not finite (never meant to be there) is
    written as null, never as the ``Infinity``/``NaN`` that JSON does not have."""
    try:
        return json.dumps(obj, allow_nan=False) + "\n"
    except ValueError:
        return json.dumps(_finite_or_null(obj), allow_nan=False) + "\n"


def _finite_or_null(obj):
    if isinstance(obj, dict):
        return {k: _finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_null(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


# Signals whose default action ends the process (Term or Core) and that a program may
# catch, plus the three that suspend it (a suspended run would hold the last currents for
# as long as it stays stopped, so a suspend request is a stop: coils zeroed, then exit).
# Not here: SIGKILL and SIGSTOP (uncatchable), and the synchronous faults SIGSEGV, SIGBUS,
# SIGFPE, SIGILL, SIGABRT, SIGSYS, SIGTRAP, which mean the interpreter itself is broken
# and cannot safely run Python code (docs/rig.md, "Safety", says what covers those).
_STOP_SIGNAL_NAMES = ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT", "SIGPIPE", "SIGALRM", "SIGUSR1",
                      "SIGUSR2", "SIGXCPU", "SIGXFSZ", "SIGVTALRM", "SIGPROF", "SIGIO", "SIGPWR",
                      "SIGSTKFLT", "SIGTSTP", "SIGTTIN", "SIGTTOU")
SUSPEND_SIGNALS = tuple(getattr(signal, n) for n in ("SIGTSTP", "SIGTTIN", "SIGTTOU") if hasattr(signal, n))


def stop_signals() -> tuple[int, ...]:
    """Every catchable signal that would end or suspend the run on this platform,
    including the real-time signals (default action: terminate)."""
    sigs = {getattr(signal, n) for n in _STOP_SIGNAL_NAMES if hasattr(signal, n)}
    if hasattr(signal, "SIGRTMIN"):
        sigs |= set(range(signal.SIGRTMIN, signal.SIGRTMAX + 1))
    valid = signal.valid_signals() if hasattr(signal, "valid_signals") else sigs
    return tuple(sorted(s for s in sigs if s in valid))


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:  # a real-time signal has no name of its own
        return f"SIGRTMIN+{signum - signal.SIGRTMIN}" if hasattr(signal, "SIGRTMIN") else f"signal {signum}"


class _Signals:
    """Every signal of :func:`stop_signals` raises :class:`Stopped` once; later ones (and
    any during the shutdown) are only noted, so that nothing interrupts switching the
    coils off. While holding, the suspend signals are ignored outright: a background
    process writing to its terminal gets SIGTTOU on every write, and a noted-and-restarted
    write would loop."""

    def __init__(self):
        self.holding = False
        self.noted: list[int] = []
        self._previous = {}

    def _handler(self, signum, frame):
        if self.holding:
            self.noted.append(signum)
            return
        self.hold()
        raise Stopped(signum, signal_name(signum))

    def hold(self) -> None:
        self.holding = True
        if self._previous:  # installed (main thread only)
            for sig in SUSPEND_SIGNALS:
                if sig in self._previous:
                    signal.signal(sig, signal.SIG_IGN)

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in stop_signals():
                try:
                    self._previous[sig] = signal.signal(sig, self._handler)
                except (OSError, ValueError):  # reserved by the C library on this platform
                    pass
        return self

    def __exit__(self, *exc):
        for sig, previous in self._previous.items():
            signal.signal(sig, previous if previous is not None else signal.SIG_DFL)


@contextlib.contextmanager
def signals_deferred():
    """Block the stop signals over a few statements that must not be split by a stop
    (one that arrives meanwhile is delivered, and raises, right after). Main thread only."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "pthread_sigmask"):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, stop_signals())
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def serial_links(rig: RigConfig):
    """Link factory of a real run: a SerialLink per port, a VisaLink per VISA resource; a
    protocol with its own ``open_link`` (the camera tracker) opens its own link instead."""
    factory = LinkFactory(rig.reply_timeout_s, rig.visa_backend)

    def open_link(dev):
        opener = getattr(dev.protocol, "open_link", None)
        if opener is not None:
            return opener(dev, rig.reply_timeout_s)
        return factory(dev)
    return open_link


class Runner:
    """Executes checked rows on a rig. ``link_factory(DeviceConfig) -> link``;
    ``clock``/``sleep`` are swappable so a dry run can pass time without waiting."""

    def __init__(self, rig: RigConfig, rows: tuple[Row, ...], link_factory, *, log: RunLog | None = None,
                 meta: dict | None = None, clock=time.monotonic, sleep=time.sleep, controller=None):
        """``controller``: a :class:`~mcr_opt.rig.closed_loop.ClosedLoopController` for
        ``--closed-loop`` (needs a tracker), or None to run the schedule as it is."""
        self.rig = rig
        self.controller = controller
        if controller is not None and rig.tracker is None:
            raise ValueError("a closed-loop run needs a [tracker] in the rig file")
        self.tracker = None
        self.readings: TrackerReadings | None = None  # the tracker's reads, checked (readings.py)
        self.missing = MissingReadings(rig.tracker_policy) if controller is not None else None
        self._inserted_steps = 0
        self._position_origin: int | None = None  # the inserter's reported position at the probe
        self.rows = rows
        self.link_factory = link_factory
        self.log = log
        self.meta = meta or {}
        self.clock = clock
        self.sleep = sleep
        self.links: dict[str, object] = {}
        self.supplies = []
        self.drive = CoilDrive(rig, self.supplies, clock, sleep)  # start, rows, ramps, relays, teslameter
        self.inserter = None
        self._t0 = None

    # ------------------------------------------------------------------ the run
    def run(self) -> Outcome:
        """Run the whole schedule; never raises for a rig fault, a log failure or a signal.

        Whatever ends the run (the last row, a fault, a signal, a failed log write, any
        exception) passes through the same shutdown before this returns.
        """
        out = Outcome()
        with _Signals() as signals:
            try:
                try:
                    self._write("start", rows=len(self.rows), rate_hz=self.rig.rate_hz,
                                reply_timeout_s=self.rig.reply_timeout_s,
                                coil_mT_per_A=self.rig.coil.mT_per_A.tolist(),
                                coil_offset_mT=self.rig.coil.offset_mT.tolist(),
                                ports={d.name: d.location for d in self.rig.devices},
                                **({"dwell": dwell} if (dwell := dwell_rows(self.rows)) else {}), **self.meta)
                    self._open_and_start(out)
                    self._stream(out)
                    out.status, out.exit_code = "completed", 0
                except BaseException as exc:  # noqa: BLE001 - every fault ends in the shutdown
                    signals.hold()
                    self._record(out, exc)
            except BaseException as exc:  # noqa: BLE001 - a signal inside the handler above
                signals.hold()
                self._record(out, exc)
            signals.hold()
            out.shutdown = self.shutdown()
            for link in self.links.values():
                link.close()
            if self.missing is not None:
                out.closed_loop = self.missing.summary()
            try:
                self._write("end", outcome=out.status, reason=out.reason, rows_done=out.rows_done,
                            row_in_progress=out.row_in_progress, shutdown=out.shutdown,
                            exit_code=out.exit_code, t_s=self._elapsed(),
                            **({"closed_loop": out.closed_loop} if out.closed_loop else {}))
            except LogFailed as exc:
                out.log_error = out.log_error or str(exc)
            except BaseException as exc:  # noqa: BLE001 - the coils are off; report, never raise
                out.log_error = out.log_error or f"end line not written: {type(exc).__name__}: {exc}"
        return out

    def _record(self, out: Outcome, exc: BaseException) -> None:
        if isinstance(exc, LogFailed):
            out.log_error = str(exc)
        if isinstance(exc, Stopped):
            out.status, out.exit_code = "stopped", 128 + exc.signum
            out.reason = str(exc)
        elif isinstance(exc, KeyboardInterrupt):
            out.status, out.exit_code, out.reason = "stopped", 130, "stopped by KeyboardInterrupt"
        else:  # a RigFault, or a bug or unforeseen error: a fault like any other
            out.status, out.exit_code, out.reason = "fault", 1, f"{type(exc).__name__}: {exc}"

    def _open_and_start(self, out: Outcome) -> None:
        rig = self.rig
        for dev in rig.supplies:
            self.links[dev.name] = self.link_factory(dev)
            self.supplies.append(dev.protocol(self.links[dev.name], dev.options))
        dev = rig.inserter
        self.links[dev.name] = self.link_factory(dev)
        self.inserter = dev.protocol(self.links[dev.name], dev.options)
        if rig.tracker is not None:
            dev = rig.tracker
            self.links[dev.name] = self.link_factory(dev)
            self.tracker = dev.protocol(self.links[dev.name], dev.options)
            self.readings = TrackerReadings(self.tracker, rig.tracker_policy, 1.0 / rig.rate_hz, self.clock)
        for axis, supply in zip(AXES, self.supplies):
            out.idn[axis] = supply.identify()
        out.idn.update(self.drive.open_extras(self.link_factory, self.links))
        self.inserter.probe()
        if rig.inserter_readback:
            self._position_origin = self.inserter.position()
        if self.readings is not None:
            self.readings.probe()  # a dead or implausible tracker is found before any current flows
        started = self.drive.start(self.rows)
        self._write("ready", idn=out.idn, **started)

    def _stream(self, out: Outcome) -> None:
        rig = self.rig
        period = 1.0 / rig.rate_hz
        self._t0 = self.clock()
        for row in self.rows:
            out.row_in_progress = row.index
            # Absolute deadlines: a late row never delays the ones after it.
            deadline = self._t0 + row.start(rig.rate_hz)
            self._wait(deadline)
            late = self.clock() - deadline
            if late > period:
                # The process was suspended (SIGSTOP, a debugger, a starved machine) or a
                # reply took that long: the overdue rows must not go out as a burst.
                raise RigFault(f"row {row.index} is {late:.3f} s late (more than one period, "
                               f"{period:.3f} s): the run was suspended or stalled; stopping "
                               "instead of sending overdue rows")
            t_s, wall = self._elapsed(), time.time()
            entry = dict(row=row.index, time=wall, t_s=t_s, insertion_m=row.insertion_m)
            if row.dwell_s:
                entry["dwell_s"] = row.dwell_s  # held longer: its change needs it (docs/rig.md, feasibility)
            self._check_position(entry)  # the inserter really where the last row sent it
            field_T, currents = row.field_T, row.currents_A
            if self.readings is not None:
                # points-v1 (docs/file-formats.md): read before the row's currents are set,
                # timed, and checked for plausibility at the insertion really made
                reading = self.readings.read(self._inserted_steps / rig.steps_per_mm)
                entry["measured_points_mm"] = reading.received
                if reading.reason:
                    entry["tracker"] = reading.reason
                if getattr(self.tracker, "last_timestamp", None) is not None:  # a camera's frame time
                    entry["measured_at"] = self.tracker.last_timestamp
                if self.controller is not None:
                    field_T, currents, entry["closed_loop"] = self._correct(row, reading, deadline + period *
                                                                            rig.correction_deadline)
            entry.update(self.drive.before_row(row.index))  # settled read-back, teslameter
            why = check_currents(currents, rig)  # last guard before the wire
            if why:
                raise RigFault(f"row {row.index}: refusing to send: {why}")
            entry.update(self.drive.set(row.index, currents, row.duration(rig.rate_hz)))
            if self.controller is not None:
                self.controller.sent(row.index, field_T)
            entry.update(field_T=list(field_T), currents_A=list(currents), steps=row.steps)
            if rig.readback:
                entry["readback_A"] = self._read_back(currents)
            self.inserter.move(row.steps)
            self._inserted_steps += row.steps
            with signals_deferred():  # a logged row is a counted row, and the other way round
                self._write("row", **entry)
                out.rows_done += 1
        out.row_in_progress = None
        if self.rows:  # the last field holds its time too
            last = self.rows[-1]
            self._wait(self._t0 + last.start(rig.rate_hz) + last.duration(rig.rate_hz))
        final: dict = {}
        self._check_position(final)
        if self.readings is not None and self.meta.get("observe"):
            # an observed run also measures the robot after its last row (every other
            # reading is taken before its row's field): the full insertion is seen too
            reading = self.readings.read(self._inserted_steps / rig.steps_per_mm)
            final.update(measured_points_mm=reading.received, insertion_m=self.rows[-1].insertion_m if self.rows
                         else 0.0, **({"tracker": reading.reason} if reading.reason else {}))
            self._write("final_reading", t_s=self._elapsed(), **final)

    def _correct(self, row: Row, reading, compute_deadline: float):
        """The closed-loop field of a row, checked against every coil limit. A row
        without a usable reading, or whose correction fails, is late or is refused, goes
        out open loop: the controller's fallback, which ramps the last correction back
        toward the schedule within the row limit. Each open-loop row counts in the
        missing-reading policy (readings.py), which ends the run before the row goes out."""
        t_start = self.clock()
        proposal, status = None, None
        judge = getattr(self.controller, "frame_check", None)
        if reading.points is not None and judge is not None:
            verdict = judge.judge(reading.points, self.controller.predicted_points_mm(), row=row.index)
            if verdict is not None and verdict.policy == "stop":
                raise FrameRefused(f"row {row.index}: tracker frame refused, {verdict.reason} (policy: stop; "
                                   "docs/closed_loop.md)")
            if verdict is not None:
                status = f"refused frame: {verdict.reason}"
        if status is None and reading.points is None:
            status = reading.reason
        elif status is None:
            try:
                proposal = self.controller.step(row.index, reading.points)
            except (np.linalg.LinAlgError, FloatingPointError, ValueError) as exc:
                status = f"controller: {type(exc).__name__}: {exc}"
            except ArithmeticError as exc:  # NoSafeField: no field within every limit
                raise RigFault(f"row {row.index}: {exc}") from None
        if proposal is not None and self.clock() > compute_deadline:
            status = f"late: the correction took {self.clock() - t_start:.3f} s"
        field_T = None
        if proposal is not None and status is None:
            field_T = np.asarray(proposal.field_T, dtype=float)
            why = self._refusal(field_T)
            if why:
                status = f"refused: {why}"
        info = proposal.to_log() if proposal is not None else {}
        if status is not None:
            self.missing.note(row.index, status)  # may end the run: this row has not gone out
            try:
                fallback = self.controller.fallback(row.index)
            except ArithmeticError as exc:
                raise RigFault(f"row {row.index}: open loop, but {exc}") from None
            field_T = np.asarray(fallback.field_T, dtype=float)
            why = self._refusal(field_T)
            if why:
                raise RigFault(f"row {row.index}: open loop, and the fallback field is refused: {why}")
            sent = fallback.to_log()
            if proposal is not None:  # keep the estimate's numbers; say what was proposed
                info["proposed_correction_T"] = info["correction_T"]
                sent = {k: sent[k] for k in ("scheduled_field_T", "correction_T", "limited")}
            info = {**info, **sent, "status": f"open loop ({status})"}
        else:
            self.missing.note(row.index, None)
            info["status"] = "corrected"
        info["compute_s"] = self.clock() - t_start
        if judge is not None:
            info.update(judge.measures)
        currents = self.rig.coil.currents_A(field_T * 1e3)
        return tuple(float(b) for b in field_T), tuple(float(c) for c in currents), info

    def _refusal(self, field_T) -> str | None:
        """Why a proposed field may not go out (not finite, beyond a coil limit), or None."""
        bad = None if np.all(np.isfinite(field_T)) else (0, "not finite")
        bad = bad or check_field(field_T * 1e3, self.rig)
        return bad[1] if bad else check_currents(self.rig.coil.currents_A(field_T * 1e3), self.rig)

    def _check_position(self, entry: dict) -> None:
        """The inserter's reported position against every step sent so far (from where it
        was at the probe), polled for at most ``reply_timeout_s``: an ``OK`` confirms a
        move's receipt, not its end, and a move that did not complete is a fault before
        the next row's field goes out."""
        if self._position_origin is None:
            return
        want = self._position_origin + self._inserted_steps
        end = self.clock() + self.rig.reply_timeout_s
        while True:
            got = self.inserter.position()
            if got == want:
                entry["inserter_steps"] = got - self._position_origin
                return
            if self.clock() > end:
                raise RigFault(f"inserter: reports {got - self._position_origin} steps, "
                               f"{self._inserted_steps} were sent: the move did not complete "
                               f"within reply_timeout_s {self.rig.reply_timeout_s:g} s")
            self.sleep(0.005)

    def _read_back(self, currents) -> list[float]:
        values = [supply.read_current() for supply in self.supplies]
        tol = self.rig.readback_tolerance_A
        if tol is not None:
            for axis, got, want in zip(AXES, values, currents):
                if abs(got - want) > tol:
                    raise BadReply(f"{axis}: reads {got:.4f} A, set {want:.4f} A "
                                   f"(beyond tolerance_A {tol:g})")
        return values

    def _wait(self, deadline: float) -> None:
        remaining = deadline - self.clock()
        if remaining > 0:
            self.sleep(remaining)

    def _elapsed(self):
        return None if self._t0 is None else self.clock() - self._t0

    def _write(self, event: str, **fields) -> None:
        if self.log is not None:
            self.log.write(event, **{"time": time.time(), **fields})

    # ------------------------------------------------------------------ shutdown
    def shutdown(self) -> dict:
        """Zero and switch off every supply (with ``[coil.electrics]``: ramped within the
        slew bound, outputs off once the read-back is at zero; :mod:`.drive`), then stop
        the inserter; each command in its own try (each write bounded by the link's
        timeout). Returns per device "ok" or the errors."""
        result = self.drive.shutdown()
        result["inserter"] = "not opened" if self.inserter is None else _attempt((self.inserter.stop,), ((),))
        return result


def dwell_rows(rows) -> list[dict]:
    """The rows held longer than a period (docs/rig.md, feasibility), for the log and the user."""
    return [{"row": r.index, "dwell_s": r.dwell_s, "why": r.dwell_why} for r in rows if r.dwell_s]


class VirtualClock:
    """Time that passes only when slept: a dry run prints the schedule's times at once."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


def dry_run(rig: RigConfig, rows, out, controller=None) -> Outcome:
    """Walk the real loop with printing links and simulated answers; open no port."""
    from .lab_sims import wire_responders
    from .instrument_sims import StraightPlant

    clock = VirtualClock()
    robot = StraightPlant(rig.steps_per_mm)  # what the simulated tracker sees
    responders = {dev.name: dev.protocol.responder(dev.name) for dev in rig.devices if dev.protocol.responder}
    wire_responders(responders)
    if rig.teslameter is not None and hasattr(responders.get("teslameter"), "P"):
        meter, model = responders["teslameter"], rig.teslameter.field_model or rig.coil
        meter.P, meter.M, meter.offset_mT = rig.teslameter.probe_axes, model.mT_per_A, model.offset_mT

    def links(dev):
        if dev.name not in responders:
            raise RigFault(f"{dev.name}: protocol {dev.protocol.protocol!r} has no simulated "
                           "responder, so it cannot be dry-run")
        sim = responders[dev.name]
        if dev is rig.inserter and hasattr(sim, "on_move"):
            sim.on_move = robot.moved
        if dev is rig.tracker and hasattr(sim, "plant"):
            sim.plant = robot
        return DryLink(dev.name, sim, clock, out)

    if controller is not None:
        # the dry run's robot is straight whatever the field: judged against the
        # controller's predicted shape it would be refused; the stream is what is shown
        controller.frame_check = None
    print(f"# {'t_s':>7}  {'device':<9}command", file=out)
    return Runner(rig, rows, links, clock=clock, sleep=clock.sleep, controller=controller).run()
