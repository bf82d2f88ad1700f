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

import json
import signal
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .config import AXES, RigConfig, Row, check_currents, check_field
from .transport import BadReply, DryLink, RigFault, SerialLink, Stopped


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
        line = json.dumps({"event": event, **fields}) + "\n"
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


def serial_links(rig: RigConfig):
    """Link factory of a real run: one SerialLink per device, opened now; a protocol with
    its own ``open_link`` (the camera tracker) opens its own link instead."""
    def open_link(dev):
        opener = getattr(dev.protocol, "open_link", None)
        if opener is not None:
            return opener(dev, rig.reply_timeout_s)
        return SerialLink(dev.name, dev.port, dev.baudrate, rig.reply_timeout_s)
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
        self._tracker_errors = 0
        self.rows = rows
        self.link_factory = link_factory
        self.log = log
        self.meta = meta or {}
        self.clock = clock
        self.sleep = sleep
        self.links: dict[str, object] = {}
        self.supplies = []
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
                                ports={d.name: d.port for d in self.rig.devices}, **self.meta)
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
            try:
                self._write("end", outcome=out.status, reason=out.reason, rows_done=out.rows_done,
                            row_in_progress=out.row_in_progress, shutdown=out.shutdown,
                            exit_code=out.exit_code, t_s=self._elapsed())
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
        for axis, supply in zip(AXES, self.supplies):
            out.idn[axis] = supply.identify()
        self.inserter.probe()
        if self.tracker is not None:
            self._read_tracker()  # a dead tracker is found before any current flows
        for supply in self.supplies:
            supply.zero()
            supply.output(True)
        self._write("ready", idn=out.idn)

    def _stream(self, out: Outcome) -> None:
        rig = self.rig
        period = 1.0 / rig.rate_hz
        self._t0 = self.clock()
        for row in self.rows:
            out.row_in_progress = row.index
            # Absolute deadlines: a late row never delays the ones after it.
            deadline = self._t0 + row.index * period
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
            field_T, currents = row.field_T, row.currents_A
            if self.tracker is not None:
                # points-v1 (docs/file-formats.md): read before the row's currents are set
                points = self._read_tracker()
                entry["measured_points_mm"] = None if points is None else points.tolist()
                if getattr(self.tracker, "last_timestamp", None) is not None:  # a camera's frame time
                    entry["measured_at"] = self.tracker.last_timestamp
                if self.controller is not None:
                    field_T, currents, entry["closed_loop"] = self._correct(row, points, deadline + period *
                                                                            rig.correction_deadline)
            why = check_currents(currents, rig)  # last guard before the wire
            if why:
                raise RigFault(f"row {row.index}: refusing to send: {why}")
            for supply, amps in zip(self.supplies, currents):
                supply.set_current(amps)
            if self.controller is not None:
                self.controller.sent(row.index, field_T)
            entry.update(field_T=list(field_T), currents_A=list(currents), steps=row.steps)
            if rig.readback:
                entry["readback_A"] = self._read_back(currents)
            self.inserter.move(row.steps)
            self._write("row", **entry)
            out.rows_done += 1
        out.row_in_progress = None
        self._wait(self._t0 + len(self.rows) * period)  # the last field holds one period too

    def _read_tracker(self):
        """One tracker reading: the points (mm) or None for an ``ERR``; the second
        ``ERR`` in a row is a fault (docs/file-formats.md, points-v1), as is a late or malformed answer."""
        points, reason = self.tracker.read_points()
        if points is None:
            self._tracker_errors += 1
            if self._tracker_errors >= 2:
                raise BadReply(f"tracker: answered ERR twice in a row ({reason})")
            return None
        self._tracker_errors = 0
        return points

    def _correct(self, row: Row, points, compute_deadline: float):
        """The closed-loop field of a row, checked against every coil limit; the
        scheduled field (checked at the door) when the correction is late or refused."""
        t_start = self.clock()
        info = {}
        try:
            proposal = self.controller.step(row.index, points if points is not None else np.zeros((0, 3)))
        except (np.linalg.LinAlgError, FloatingPointError, ValueError) as exc:
            # a numerical failure of the estimator is not a rig fault: run the schedule
            return row.field_T, row.currents_A, {"status": "failed", "reason": f"{type(exc).__name__}: {exc}",
                                                 "compute_s": self.clock() - t_start}
        info.update(proposal.to_log())
        info["compute_s"] = self.clock() - t_start
        field_T = np.asarray(proposal.field_T, dtype=float)
        if self.clock() > compute_deadline:
            info["status"] = "late: scheduled field sent"
            return row.field_T, row.currents_A, info
        bad = None if np.all(np.isfinite(field_T)) else (0, "not finite")
        bad = bad or check_field(field_T * 1e3, self.rig)
        currents = self.rig.coil.currents_A(field_T * 1e3)
        why = (bad[1] if bad else None) or check_currents(currents, self.rig)
        if why:
            info["status"] = f"refused ({why}): scheduled field sent"
            return row.field_T, row.currents_A, info
        info["status"] = "corrected"
        return tuple(float(b) for b in field_T), tuple(float(c) for c in currents), info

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
        """Zero and switch off every supply, then stop the inserter; each command in
        its own try (each write bounded by the link's timeout). Returns per device
        "ok" or the errors."""
        result = {}
        for dev, supply in zip(self.rig.supplies, self.supplies):
            result[dev.name] = _attempt((supply.zero, supply.output), ((), (False,)))
        for dev in self.rig.supplies[len(self.supplies):]:
            result[dev.name] = "not opened"
        result["inserter"] = "not opened" if self.inserter is None else _attempt((self.inserter.stop,), ((),))
        return result


def _attempt(calls, arguments) -> str:
    errors = []
    for call, args in zip(calls, arguments):
        try:
            call(*args)
        except BaseException as exc:  # noqa: BLE001 - keep going: the next command may work
            errors.append(f"{call.__name__}: {exc}")
    return "; ".join(errors) or "ok"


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
    clock = VirtualClock()

    def links(dev):
        responder = dev.protocol.responder
        if responder is None:
            raise RigFault(f"{dev.name}: protocol {dev.protocol.protocol!r} has no simulated "
                           "responder, so it cannot be dry-run")
        return DryLink(dev.name, responder(dev.name), clock, out)

    print(f"# {'t_s':>7}  {'device':<9}command", file=out)
    return Runner(rig, rows, links, clock=clock, sleep=clock.sleep, controller=controller).run()
