"""Line transport to one instrument, and the faults the run loop acts on.

:class:`SerialLink` speaks "\\n"-framed ASCII lines over any pyserial URL (a device
path, ``socket://``, ``rfc2217://``, ``loop://``); every wait is bounded by the
rig's ``reply_timeout_s``. :class:`DryLink` takes the same calls for ``--dry-run``:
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


class SerialLink:
    """One instrument on one pyserial port: ``send`` a line, ``query`` a line for a line."""

    def __init__(self, name: str, url: str, baudrate: int, timeout_s: float):
        import serial  # imported here: --dry-run and coil-fit need no pyserial

        self.name = name
        self.timeout_s = timeout_s
        self._serial = serial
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
            self.port.write(line.encode("ascii") + b"\n")
        except Exception as exc:  # noqa: BLE001 - SerialException, OSError, termios.error
            raise self._fail(exc, f"sending {line!r}") from None

    def query(self, line: str) -> str:
        """Send ``line`` and return the one reply line (without "\\r\\n").

        Stale input is discarded first, so a late answer to an earlier query can never
        be taken for this one. No complete line within ``timeout_s`` is a DeviceTimeout.
        """
        try:
            self.port.reset_input_buffer()
        except Exception as exc:  # noqa: BLE001
            raise self._fail(exc, f"before {line!r}") from None
        self.send(line)
        deadline = time.monotonic() + self.timeout_s
        buf = bytearray()
        try:
            while b"\n" not in buf:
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
        reply = bytes(buf).partition(b"\n")[0]
        try:
            return reply.rstrip(b"\r").decode("ascii")
        except UnicodeDecodeError:
            raise BadReply(f"{self.name}: non-ASCII reply to {line!r}: {reply!r}") from None

    def close(self) -> None:
        try:
            self.port.close()
        except Exception:  # noqa: BLE001 - closing a lost port may fail; nothing to save
            pass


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
