"""``mcr-opt rig-sim --out RIG.toml [--duration S]``: a simulated rig to rehearse a run.

Starts three simulated SCPI supplies and a uStepper on pseudo-terminals, prints their
port paths, writes a ready rig file naming them and serves until Ctrl-C, SIGTERM or
``--duration`` seconds; then prints what each instrument ended in.
"""

from __future__ import annotations

import signal
import threading
import time

from ..errors import InputError
from ..fileio import atomic_write_text
from .simulator import SimulatedRig


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="rig-sim.toml", metavar="RIG.toml",
                        help="rig file to write (default: rig-sim.toml)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds (default: run until Ctrl-C or SIGTERM)")
    parser.add_argument("--rate-hz", type=float, default=2.0, help="rate_hz of the rig file (default 2)")
    parser.add_argument("--reply-timeout-s", type=float, default=1.0,
                        help="reply_timeout_s of the rig file (default 1.0)")
    parser.add_argument("--echo", action="store_true", help="print every command as it arrives")


def write_checked_rig(path, text: str) -> None:
    """Write the rig file only if ``mcr-opt run`` would accept it: the text goes through
    the same reader (:func:`~mcr_opt.rig.config.read_rig`) from a temporary file in the
    target folder first, so rig-sim can never hand out a rig file that ``run`` refuses
    (e.g. ``--rate-hz 5000`` beyond the reader's 1000 Hz)."""
    import os
    import tempfile
    from pathlib import Path

    from .config import read_rig

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".check.toml", dir=target.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        try:
            read_rig(tmp)
        except InputError as exc:
            raise InputError("command line", exc.key or None,
                             f"rig-sim would write a rig file that mcr-opt run refuses: {exc.message}") from None
    finally:
        os.unlink(tmp)
    atomic_write_text(target, text)


def run(args) -> int:
    for name in ("duration", "rate_hz", "reply_timeout_s"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            raise InputError("command line", f"--{name.replace('_', '-')}", f"must be > 0, got {value}")
    start = None

    def echo(name, t, line):
        print(f"{t - start:9.3f}  {name:<9}{line}", flush=True)

    done = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: done.set())
    rig = SimulatedRig(on_command=echo if args.echo else None)
    try:
        start = time.monotonic()
        rig.start()
        write_checked_rig(args.out, rig.rig_toml(rate_hz=args.rate_hz, reply_timeout_s=args.reply_timeout_s))
        for name, inst in rig.instruments.items():
            print(f"{name:<9}{inst.path}")
        print(f"rig file: {args.out}  (mcr-opt run SOLUTION.json --rig {args.out})", flush=True)
        try:
            done.wait(args.duration)
        except KeyboardInterrupt:
            pass
    finally:
        rig.stop()
        signal.signal(signal.SIGTERM, previous)
    for axis, inst in rig.supplies.items():
        sim = inst.responder
        print(f"{axis}: {len(inst.received)} commands, CURR {sim.current_A:g} A, "
              f"output {'ON' if sim.output_on else 'off'}")
    ins = rig.inserter.responder
    print(f"inserter: {len(rig.inserter.received)} commands, position {ins.position_steps} steps, "
          f"{'stopped' if ins.stopped else 'not stopped'}")
    return 0
