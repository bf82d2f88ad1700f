"""Line transport to one instrument, and the faults the run loop acts on.

:class:`SerialLink` speaks ASCII lines (ended by "\\n", or the protocol's own
terminator such as the Genesys "\\r") over any pyserial URL (a device path,
``socket://``, ``rfc2217://``, ``loop://``); :class:`VisaLink` the same over a VISA
resource (``ASRL/dev/ttyUSB0::INSTR``, ``TCPIP::host::INSTR``, ``USB::...``, ``GPIB0::n::INSTR``)
through pyvisa with the pure-Python pyvisa-py backend (or pyvisa-sim's ``@sim``); every
wait is bounded by the rig's ``reply_timeout_s``. :class:`DryLink` takes the same calls for ``--dry-run``:
it prints each line and lets an in-process simulated instrument answer, so the dry
run walks exactly the code path of a real run, no port opened.
"""

from __future__ import annotations

import time

# The slice by which a reply's deadline is checked; a byte that arrives wakes the
# read at once, so this bounds only the timeout's overshoot, never adds latency.
_POLL_S = 0.02
# Longest reply line accepted: a tracker's centreline of a few hundred points fits; a
# device streaming garbage without a newline does not keep the loop reading for ever.
MAX_REPLY_BYTES = 65536


class RigFault(Exception):
    """A fault of the rig: the run stops, coils are switched off, exit non-zero."""


class DeviceTimeout(RigFault):
    """An expected reply (or a write) took longer than ``reply_timeout_s``."""


class DeviceLost(RigFault):
    """The port went away (unplugged, closed, I/O error) or could not be opened."""


class BadReply(RigFault):
    """An instrument answered something the protocol does not allow."""


class Stopped(BaseException):
    """SIGINT or SIGTERM arrived (a BaseException, like KeyboardInterrupt, so that
    no ``except Exception`` on the way swallows it)."""

    def __init__(self, signum: int, name: str):
        super().__init__(f"stopped by {name}")
        self.signum = signum


class _PortLink:
    """What every link on a ``port`` object shares: closing it, whatever state it is in."""

    port = None

    def close(self) -> None:
        # A VisaLink closes only its resource: pyvisa hands every link the same
        # ResourceManager per backend, and closing that would close the other links too.
        try:
            self.port.close()
        except Exception:  # noqa: BLE001 - closing a lost port may fail; nothing to save
            pass


class SerialLink(_PortLink):
    """One instrument on one pyserial port: ``send`` a line, ``query`` a line for a line."""

    def __init__(self, name: str, url: str, baudrate: int, timeout_s: float, termination: str = "\n"):
        import serial  # imported here: --dry-run and coil-fit need no pyserial

        self.name = name
        self.timeout_s = timeout_s
        self.termination = termination.encode("ascii")
        self._serial = serial
        self._interrupted = False  # a query was cut short (a signal): its reply may still come
        try:
            # exclusive: a second run (or a terminal program) cannot share the port.
            self.port = serial.serial_for_url(url, baudrate=baudrate, timeout=min(_POLL_S, timeout_s),
                                              write_timeout=timeout_s, exclusive=True)
        except Exception as exc:  # noqa: BLE001 - any failure to open is a lost device
            raise DeviceLost(f"{name}: cannot open {url}: {exc}") from None

    def _fail(self, exc: Exception, what: str) -> RigFault:
        if isinstance(exc, self._serial.SerialTimeoutException):
            return DeviceTimeout(f"{self.name}: {what}: write timed out after {self.timeout_s} s")
        return DeviceLost(f"{self.name}: {what}: {exc}")

    def send(self, line: str) -> None:
        """Write one command line (no reply expected)."""
        try:
            self.port.write(line.encode("ascii") + self.termination)
        except Exception as exc:  # noqa: BLE001 - SerialException, OSError, termios.error
            raise self._fail(exc, f"sending {line!r}") from None

    def query(self, line: str) -> str:
        """Send ``line`` and return the one reply line (without "\\r\\n").

        Stale input is discarded first, so a late answer to an earlier query can never
        be taken for this one; after a query that was cut short (a signal arrived while
        its reply was on the way), that reply is first awaited, for at most ``timeout_s``,
        and dropped. No complete line within ``timeout_s`` is a DeviceTimeout.
        """
        try:
            if self._interrupted:
                self._drain()
            self.port.reset_input_buffer()
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, f"before {line!r}") from None
        self._interrupted = True
        try:
            reply = self._exchange(line)
        except RigFault:  # a timeout, a bad or lost line: the exchange is over, nothing more will come
            self._interrupted = False
            raise
        self._interrupted = False
        return reply

    def _drain(self) -> None:
        """Wait (at most ``timeout_s``) for the reply line of a cut-short query, and drop it."""
        deadline = time.monotonic() + self.timeout_s
        buf = bytearray()
        while self.termination not in buf and time.monotonic() < deadline and len(buf) <= MAX_REPLY_BYTES:
            buf += self.port.read(max(1, self.port.in_waiting))
        self._interrupted = False

    def _exchange(self, line: str) -> str:
        self.send(line)
        deadline = time.monotonic() + self.timeout_s
        buf = bytearray()
        try:
            while self.termination not in buf:
                if time.monotonic() > deadline:
                    raise DeviceTimeout(f"{self.name}: no reply to {line!r} within {self.timeout_s} s"
                                        + (f" (partial {bytes(buf)!r})" if buf else ""))
                buf += self.port.read(max(1, self.port.in_waiting))
                if len(buf) > MAX_REPLY_BYTES:
                    raise BadReply(f"{self.name}: reply to {line!r} longer than {MAX_REPLY_BYTES} bytes")
        except RigFault:
            raise
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, f"reading the reply to {line!r}") from None
        # The first line is the reply; anything after it is discarded with the stale
        # input before the next query (framing stays line-exact either way).
        reply = bytes(buf).partition(self.termination)[0]
        try:
            return reply.strip(b"\r\n").decode("ascii")
        except UnicodeDecodeError:
            raise BadReply(f"{self.name}: non-ASCII reply to {line!r}: {reply!r}") from None


class VisaLink(_PortLink):
    """One instrument on one VISA resource, through pyvisa: the calls of :class:`SerialLink`.

    ``backend`` is pyvisa's: ``"@py"`` (pyvisa-py, pure Python, the default) or a
    pyvisa-sim file ``"PATH.yaml@sim"`` to rehearse a rig file without hardware. Serial
    resources get ``baudrate``; the terminator is the protocol's on both directions.
    """

    def __init__(self, name: str, resource: str, baudrate: int, timeout_s: float, termination: str = "\n",
                 backend: str = "@py"):
        self.name = name
        self.timeout_s = timeout_s
        self.resource = resource
        self._interrupted = False  # a query was cut short (a signal): its reply may still come
        try:
            import pyvisa

            self._errors = (pyvisa.errors.VisaIOError, pyvisa.errors.InvalidSession, OSError, ValueError)
            self._rm = pyvisa.ResourceManager(backend)
            kwargs = dict(read_termination=termination, write_termination=termination,
                          timeout=max(1, int(round(timeout_s * 1000))))
            if resource.upper().startswith("ASRL"):
                kwargs["baud_rate"] = baudrate
            self.port = self._rm.open_resource(resource, **kwargs)
        except Exception as exc:  # noqa: BLE001 - any failure to open is a lost device
            raise DeviceLost(f"{name}: cannot open VISA resource {resource}: {exc}") from None
        self._lock_serial()
        self._timeout_code = pyvisa.constants.StatusCode.error_timeout
        self._discard = pyvisa.constants.BufferOperation.discard_read_buffer

    def _lock_serial(self) -> None:
        """Hold a serial resource exclusively, as :class:`SerialLink` does (pyvisa-py
        does not lock): a second run, or a terminal program, cannot share the port."""
        session = getattr(getattr(self.port, "visalib", None), "sessions", {}).get(self.port.session)
        fd = getattr(getattr(session, "interface", None), "fd", None)
        if not isinstance(fd, int):
            return  # not a local serial port (LAN, USB, GPIB, a simulation): nothing to lock
        import fcntl

        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            self.close()
            raise DeviceLost(f"{self.name}: cannot open VISA resource {self.resource}: could not exclusively "
                             f"lock the port ({exc.strerror}); another program holds it") from None

    def _fail(self, exc: Exception, what: str) -> RigFault:
        if getattr(exc, "error_code", None) == self._timeout_code:
            return DeviceTimeout(f"{self.name}: {what}: no reply within {self.timeout_s} s")
        return DeviceLost(f"{self.name}: {what}: {exc}")

    def send(self, line: str) -> None:
        try:
            self.port.write(line)
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, f"sending {line!r}") from None

    def query(self, line: str) -> str:
        """``line`` out, one reply line back; stale input discarded first where the
        session can (serial and socket sessions; others have none to discard), and the
        reply of a query that was cut short awaited (at most the timeout) and dropped."""
        if self._interrupted:
            try:
                self.port.read()
            except Exception:  # noqa: BLE001 - a timeout here only means it never came
                pass
            self._interrupted = False
        try:
            self.port.flush(self._discard)
        except Exception:  # noqa: BLE001 - not every session type has a read buffer
            pass
        self._interrupted = True  # from before the write: a signal may land just after it
        try:
            self.send(line)
        except RigFault:
            self._interrupted = False
            raise
        try:
            reply = self.port.read()
        except UnicodeDecodeError:
            self._interrupted = False
            raise BadReply(f"{self.name}: non-ASCII reply to {line!r}") from None
        except Exception as exc:  # noqa: BLE001
            self._interrupted = False
            raise self._fail(exc, f"reading the reply to {line!r}") from None
        self._interrupted = False
        if len(reply) > MAX_REPLY_BYTES:
            raise BadReply(f"{self.name}: reply to {line!r} longer than {MAX_REPLY_BYTES} bytes")
        if not reply.isascii():
            raise BadReply(f"{self.name}: non-ASCII reply to {line!r}: {reply[:40]!r}")
        return reply.strip("\r\n")


class LinkFactory:
    """Opens the link of a device of the rig file: a :class:`VisaLink` for a ``resource``,
    a :class:`SerialLink` for a ``port``, with the protocol's terminator. Devices at the
    same location (units on one multi-drop line) share one link."""

    def __init__(self, timeout_s: float, visa_backend: str = "@py"):
        self.timeout_s = timeout_s
        self.visa_backend = visa_backend
        self._open: dict[str, object] = {}

    def __call__(self, dev):
        where = dev.location
        if where not in self._open:
            term = getattr(dev.protocol, "termination", "\n")
            if dev.resource is not None:
                self._open[where] = VisaLink(dev.name, dev.resource, dev.baudrate, self.timeout_s, term,
                                             self.visa_backend)
            else:
                self._open[where] = SerialLink(dev.name, dev.port, dev.baudrate, self.timeout_s, term)
        return self._open[where]


class DryLink:
    """Stands in for a SerialLink in ``--dry-run``: prints, and a responder answers."""

    def __init__(self, name: str, responder, clock, out):
        self.name = name
        self.responder = responder  # an object with .respond(line) -> str | None
        self.clock = clock
        self.out = out

    def send(self, line: str) -> None:
        print(f"{self.clock():9.3f}  {self.name:<9}{line}", file=self.out)
        self.responder.respond(line)

    def query(self, line: str) -> str:
        print(f"{self.clock():9.3f}  {self.name:<9}{line}", file=self.out)
        reply = self.responder.respond(line)
        return "" if reply is None else reply

    def close(self) -> None:
        pass
