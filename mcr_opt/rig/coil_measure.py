"""Teslameter readings for ``mcr-opt coil-fit --rig RIG.toml --measure``: the rig's
supplies step through a current pattern, and at each point, once settled, the supplies
are read back and the (three-axis) teslameter read (docs/rig.md, ``coil-fit``).

Every point is checked against the rig's field and current limits (with its present
coil model) before any port opens; the steps between points respect the slew bound
(``[coil.electrics]``); the coils go to zero through the same shutdown as a run (ramped,
outputs off at zero current) on every way out, signals included.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import InputError
from .config import AXES, check_currents, check_field
from .drive import CoilDrive
from .runner import _Signals, serial_links
from .transport import RigFault, Stopped


def current_pattern(level_A) -> np.ndarray:
    """Zero; each axis alone at +-level/2 and +-level; four mixed points; zero again:
    every axis varied independently, so the affine fit is determined (18 points)."""
    level = np.asarray(level_A, dtype=float)
    points = [np.zeros(3)]
    for k in range(3):
        for f in (0.5, 1.0, -0.5, -1.0):
            p = np.zeros(3)
            p[k] = f * level[k]
            points.append(p)
    for signs in ((1, 1, 0), (1, 0, -1), (0, -1, 1), (0.5, 0.5, 0.5)):
        points.append(np.asarray(signs, dtype=float) * level * 0.5)
    points.append(np.zeros(3))
    return np.array(points)


def check_pattern(points, rig, option: str) -> None:
    """Refuse, naming the point, a pattern point beyond the rig's limits."""
    for i, p in enumerate(points):
        why = check_currents(p, rig)
        bad = check_field(rig.coil.field_mT(p), rig)
        if why or bad:
            raise InputError("command line", option, f"point {i} {np.round(p, 4).tolist()} A: {why or bad[1]}")


def _steps_between(drive: CoilDrive, a, b) -> list[np.ndarray]:
    """Setpoints from ``a`` to ``b``, one a period, each within the slew bound."""
    e = drive.electrics
    if e is None:
        return [np.asarray(b, dtype=float)]
    for n in range(1, 10_000):
        path = [a + (b - a) * (j / n) for j in range(n + 1)]
        if all(e.step_allowed(k, p[k], q[k], drive.period) for p, q in zip(path, path[1:]) for k in range(3)):
            return path[1:]
    raise RigFault(f"cannot reach {np.round(b, 4).tolist()} A within the slew bound")


def measure(rig, points, settle_s: float, link_factory=None, clock=time.monotonic, sleep=time.sleep,
            progress=None):
    """Drive ``points`` (n, 3) A and return (read-back currents (n, 3) A, fields (n, 3) mT).

    Raises RigFault (or Stopped) after the coils were zeroed and switched off.
    """
    link_factory = link_factory or serial_links(rig)
    links, supplies = {}, []
    drive = CoilDrive(rig, supplies, clock, sleep)
    currents, fields = [], []
    error = None
    with _Signals() as signals:
        try:
            for dev in rig.supplies:
                links[dev.name] = link_factory(dev)
                supplies.append(dev.protocol(links[dev.name], dev.options))
            for supply in supplies:
                supply.identify()
            drive.open_extras(link_factory, links)
            meter = drive.field_check.meter
            drive.start()
            for i, target in enumerate(points):
                for step in _steps_between(drive, drive.sent.copy(), np.asarray(target, dtype=float)):
                    drive.set(i, step)
                    sleep(drive.period)
                sleep(settle_s)
                read = np.array([drive._signed_readback(k) for k in range(3)]) if drive.electrics is not None \
                    else np.array([s.read_current() for s in supplies])
                field = np.asarray(meter.read_mT(), dtype=float)
                if not np.all(np.isfinite(field)):
                    raise RigFault("teslameter: coil-fit --measure needs all three field components "
                                   f"(protocol {rig.teslameter.device.protocol.protocol!r} measures "
                                   f"{', '.join(a for a, v in zip(AXES, field) if np.isfinite(v))} only)")
                # the probe's axes back to the coil frame: the fit is of the coil's field
                # at the probe (a field map for [teslameter] field_map, or the coil model)
                field = drive.field_check.P.T @ field
                currents.append(read)
                fields.append(field)
                if progress is not None:
                    progress(i, read, field)
        except BaseException as exc:  # noqa: BLE001 - every way out passes the shutdown
            signals.hold()
            error = exc
        signals.hold()
        result = drive.shutdown()
        for link in links.values():
            link.close()
    if error is not None:
        failed = "; ".join(f"{k}: {v}" for k, v in result.items() if v not in ("ok", "not opened"))
        note = f" (shutdown incomplete: {failed})" if failed else " (coils zeroed and off)"
        if isinstance(error, (Stopped, KeyboardInterrupt)):
            raise error
        raise RigFault(f"{type(error).__name__}: {error}{note}") from None
    return np.array(currents), np.array(fields)
