"""``mcr-opt rig-sim --out RIG.toml [--duration S]``: a simulated rig to rehearse a run.

Starts three simulated supplies (``--supply scpi|kepco-bop|tdk-genesys``, the Genesys
with polarity relays), a uStepper and optionally a teslameter on pseudo-terminals,
prints their port paths, writes a ready rig file naming them (as VISA resources with
``--visa``) and serves until Ctrl-C, SIGTERM or ``--duration`` seconds; then prints what
each instrument ended in. With ``--plant`` a simulated robot and a points-v1 tracker
that sees it; with ``--camera`` a rendered top-view camera instead of that tracker
(docs/camera.md).
"""

from __future__ import annotations

import signal
import threading
import time

import numpy as np

from ..errors import InputError
from ..fileio import atomic_write_text
from .instrument_sims import SIM_ELECTRICS, SUPPLY_KINDS, TESLAMETER_KINDS, Plant, SimulatedRig


def add_arguments(parser) -> None:
    parser.add_argument("--out", default="rig-sim.toml", metavar="RIG.toml",
                        help="rig file to write (default: rig-sim.toml)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds (default: run until Ctrl-C or SIGTERM)")
    parser.add_argument("--rate-hz", type=float, default=2.0, help="rate_hz of the rig file (default 2)")
    parser.add_argument("--reply-timeout-s", type=float, default=1.0,
                        help="reply_timeout_s of the rig file (default 1.0)")
    parser.add_argument("--echo", action="store_true", help="print every command as it arrives")
    parser.add_argument("--supply", choices=SUPPLY_KINDS, default="scpi",
                        help="supply driver to simulate (default scpi; kepco-bop and tdk-genesys drive RL coils "
                             "of 12 mH, 1.5 ohm, 20 V compliance; tdk-genesys adds relay-v1 polarity relays)")
    parser.add_argument("--inductance-mH", type=float, default=None, metavar="MH",
                        help="each coil's inductance (default 12; with --supply kepco-bop or tdk-genesys)")
    parser.add_argument("--resistance-ohm", type=float, default=None, metavar="OHM",
                        help="each coil's resistance (default 1.5)")
    parser.add_argument("--shunt-sees-freewheel", action="store_true",
                        help="the Genesys read-back sees the coil's freewheeling current (default: it does "
                             "not, as on a supply whose freewheel diode sits outside its shunt)")
    parser.add_argument("--allow-dwell", action="store_true",
                        help="write [timing] allow_dwell = true: rows whose change needs more than a period "
                             "are held longer instead of refused (docs/rig.md, feasibility)")
    parser.add_argument("--teslameter", choices=TESLAMETER_KINDS, default=None,
                        help="add a teslameter at the workspace centre that sees the coil currents")
    parser.add_argument("--teslameter-fault", nargs=3, default=None, metavar=("AXIS", "MT", "AFTER_S"),
                        help="AFTER_S seconds after start, the field on AXIS is off the coil model by MT mT")
    parser.add_argument("--visa", action="store_true",
                        help="name the terminals as VISA resources (ASRL/dev/pts/N::INSTR) in the rig file")
    parser.add_argument("--plant", metavar="SOLUTION.json",
                        help="simulate this solution's robot, driven by what the instruments receive, "
                             "and add a points-v1 tracker that sees it")
    parser.add_argument("--plant-field-offset-mT", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                        metavar=("X", "Y", "Z"), help="stray field the plant feels on top of the coil's [mT]")
    parser.add_argument("--plant-gain", type=float, default=1.0, help="coil gain error of the plant (default 1)")
    parser.add_argument("--plant-stiffness-scale", type=float, default=1.0,
                        help="the plant robot's moduli / the design's (default 1)")
    parser.add_argument("--plant-misalignment-deg", type=float, default=0.0,
                        help="coil frame rotated about world x by this angle [deg]")
    parser.add_argument("--plant-base-offset-mm", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                        metavar=("X", "Y", "Z"), help="the plant's insertion point off along the nominal base axes "
                                                      "[mm]; the tracker still reports in the nominal frame")
    parser.add_argument("--plant-base-rotation-deg", type=float, nargs=3, default=(0.0, 0.0, 0.0),
                        metavar=("AX", "AY", "AZ"), help="the plant's insertion direction turned about the nominal "
                                                         "base x, then y, then z [deg]")
    parser.add_argument("--plant-magnetization-deg", type=float, default=0.0, metavar="D",
                        help="the plant robot as built: each link's magnetization turned by D deg about a seeded "
                             "axis normal to it (default 0)")
    parser.add_argument("--plant-magnetization-scale", type=float, default=0.0, metavar="S",
                        help="the plant robot as built: each link's moment x a seeded factor within 1 +- S")
    parser.add_argument("--plant-magnetization-seed", type=int, default=0, metavar="N",
                        help="which seeded robot the plant is (default 0)")
    parser.add_argument("--tracker-noise-mm", type=float, default=0.2,
                        help="Gaussian noise of every tracker coordinate [mm] (default 0.2)")
    parser.add_argument("--tracker-seed", type=int, default=0, help="seed of the tracker noise (default 0)")
    parser.add_argument("--camera", action="store_true",
                        help="with --plant: a top-view camera instead of the points-v1 tracker; renders the "
                             "plant into frames and writes a calibrated camera file (docs/camera.md)")
    parser.add_argument("--camera-frames", metavar="DIR",
                        help="folder of the camera's frames (default: <RIG stem>-frames beside the rig file)")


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

    fault = teslameter_fault(args)
    from ..solution import load_solution

    plant_solution = load_solution(args.plant) if args.plant is not None else None  # read once
    plant = make_plant(args, plant_solution)
    if plant is not None and args.supply == "tdk-genesys":
        raise InputError("command line", "--plant", "the plant follows bipolar supplies: use --supply scpi or kepco-bop")
    camera = make_camera(args, plant, plant_solution)
    done = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: done.set())
    electrics = None
    if args.inductance_mH is not None or args.resistance_ohm is not None:
        electrics = dict(SIM_ELECTRICS)
        for key, value in (("inductance_mH", args.inductance_mH), ("resistance_ohm", args.resistance_ohm)):
            if value is not None:
                if not (value > 0 and np.isfinite(value)):
                    raise InputError("command line", f"--{key.replace('_', '-')}", "must be a number > 0")
                electrics[key] = value
    rig = SimulatedRig(on_command=echo if args.echo else None, plant=plant, tracker_noise_mm=args.tracker_noise_mm,
                       tracker_seed=args.tracker_seed, supply=args.supply, teslameter=args.teslameter,
                       camera=camera, electrics=electrics, shunt_sees_freewheel=args.shunt_sees_freewheel)
    try:
        start = time.monotonic()
        rig.start()
        write_checked_rig(args.out, rig.rig_toml(rate_hz=args.rate_hz, reply_timeout_s=args.reply_timeout_s,
                                                 visa=args.visa,
                                                 timing_keys={"allow_dwell": True} if args.allow_dwell else None))
        for name, inst in rig.instruments.items():
            print(f"{name:<11}{inst.resource if args.visa else inst.path}")
        print(f"rig file: {args.out}  (mcr-opt run SOLUTION.json --rig {args.out})", flush=True)
        try:
            if fault is not None:
                axis, mT, after_s = fault
                if not done.wait(after_s):
                    rig.teslameter.responder.inject_fault(axis, mT)
                    print(f"teslameter: coil fault of {mT:g} mT on {axis} from now", flush=True)
            done.wait(None if args.duration is None else max(0.0, args.duration - (time.monotonic() - start)))
        except KeyboardInterrupt:
            pass
    finally:
        rig.stop()
        signal.signal(signal.SIGTERM, previous)
    for axis, inst in rig.supplies.items():
        sim = inst.responder
        print(f"{axis}: {len(inst.received)} commands, CURR {sim.current_A:g} A, "
              f"output {'ON' if sim.output_on else 'off'}")
    for axis, inst in rig.relays.items():
        relay = inst.responder
        worst = max((s[2] for s in relay.switches), default=0.0)
        print(f"polarity.{axis}: {len(relay.switches)} switches, largest current at a switch {worst:.4f} A "
              f"({len(relay.under_load)} at or above 1 % of {relay.rating_A:g} A)")
    ins = rig.inserter.responder
    print(f"inserter: {len(rig.inserter.received)} commands, position {ins.position_steps} steps, "
          f"{'stopped' if ins.stopped else 'not stopped'}")
    if plant is not None and camera is not None:
        print(f"camera: {camera.count} frames in {camera.folder}; {plant_summary(plant, plant_solution)}")
    elif plant is not None:
        print(f"tracker: {len(rig.tracker.received)} commands; {plant_summary(plant, plant_solution)}")
    return 0


def teslameter_fault(args):
    """(axis, mT, after_s) of ``--teslameter-fault``, checked, or None."""
    if args.teslameter_fault is None:
        return None
    axis, mT, after = args.teslameter_fault
    if args.teslameter is None:
        raise InputError("command line", "--teslameter-fault", "needs --teslameter")
    if axis not in ("x", "y", "z"):
        raise InputError("command line", "--teslameter-fault", f"AXIS must be x, y or z, got {axis!r}")
    try:
        mT, after = float(mT), float(after)
    except ValueError:
        raise InputError("command line", "--teslameter-fault", "MT and AFTER_S must be numbers") from None
    if not (abs(mT) <= 100 and 0 <= after <= 1e6):
        raise InputError("command line", "--teslameter-fault", "MT within +-100, AFTER_S >= 0")
    return axis, mT, after


def make_camera(args, plant, sol=None):
    """The simulated top-view camera of ``--camera`` (calibrated, frame folder emptied), or
    None; ``sol``: the plant's solution, when read already."""
    if not getattr(args, "camera", False):
        return None
    if plant is None:
        raise InputError("command line", "--camera", "needs --plant (the camera films the simulated robot)")
    from pathlib import Path

    from ..camera.render import to_base_mm
    from ..camera.rigsim import CameraSim
    from ..solution import load_solution

    out = Path(args.out)
    folder = Path(args.camera_frames) if args.camera_frames else out.with_name(f"{out.stem}-frames")
    sol = sol or load_solution(args.plant)
    path_mm = None  # the channel along the desired path
    if sol.path_points_m is not None:
        path_mm = to_base_mm(sol.path_points_m, sol.base_origin_m, sol.base_rotation)
    camera = CameraSim(folder, out.with_name(f"{out.stem}-camera.toml"), path_mm, seed=args.tracker_seed)
    camera.prepare()
    return camera


def make_plant(args, sol=None):
    """The simulated robot of ``--plant`` under the declared rig errors, or None; ``sol``:
    the plant's solution, when read already."""
    if args.plant is None:
        return None
    import numpy as np

    from ..rig_conditions import RigCondition
    from ..replay.chain import design_from_solution
    from ..solution import load_solution

    for name, low, high in (("plant_gain", 0.5, 1.5), ("plant_stiffness_scale", 0.5, 2.0),
                            ("plant_misalignment_deg", -20.0, 20.0), ("tracker_noise_mm", 0.0, 5.0),
                            ("plant_magnetization_deg", 0.0, 30.0), ("plant_magnetization_scale", 0.0, 0.5)):
        value = getattr(args, name, 0.0 if name.startswith("plant_magnetization") else None)
        if not (np.isfinite(value) and low <= value <= high):
            raise InputError("command line", f"--{name.replace('_', '-')}", f"must be in [{low:g}, {high:g}], got {value}")
    offset = np.asarray(args.plant_field_offset_mT, dtype=float)
    if not np.all(np.isfinite(offset)) or np.any(np.abs(offset) > 50):
        raise InputError("command line", "--plant-field-offset-mT", "must be three numbers within +-50 mT")
    base_offset = np.asarray(getattr(args, "plant_base_offset_mm", (0.0, 0.0, 0.0)), dtype=float)
    base_rotation = np.asarray(getattr(args, "plant_base_rotation_deg", (0.0, 0.0, 0.0)), dtype=float)
    if not np.all(np.isfinite(base_offset)) or np.any(np.abs(base_offset) > 10):
        raise InputError("command line", "--plant-base-offset-mm", "must be three numbers within +-10 mm")
    if not np.all(np.isfinite(base_rotation)) or np.any(np.abs(base_rotation) > 20):
        raise InputError("command line", "--plant-base-rotation-deg", "must be three angles within +-20 deg")
    sol = sol or load_solution(args.plant)
    design = design_from_solution(sol)[0]  # with the solution's weight, as simulate replays it
    condition = RigCondition(label="rig-sim plant", field_offset_T=tuple(offset * 1e-3), gain=args.plant_gain,
                             misalignment_rad=(float(np.radians(args.plant_misalignment_deg)), 0.0),
                             stiffness_scale=args.plant_stiffness_scale,
                             base_offset_m=tuple(float(a) * 1e-3 for a in base_offset),
                             base_rotation_rad=tuple(float(a) for a in np.radians(base_rotation)),
                             magnetization_turn_rad=float(np.radians(getattr(args, "plant_magnetization_deg", 0.0))),
                             magnetization_scale=float(getattr(args, "plant_magnetization_scale", 0.0)),
                             magnetization_seed=int(getattr(args, "plant_magnetization_seed", 0)))
    if not 0 <= condition.magnetization_seed < 2**63:
        raise InputError("command line", "--plant-magnetization-seed", "must be a non-negative integer")
    # The same coil as the rig file rig-sim writes (inline 2 mT/A, no offset).
    return Plant(design, np.eye(3) * 2.0, np.zeros(3), 200, condition)


def plant_summary(plant, sol) -> str:
    """The plant's path error (the Fig. 8 metric of docs/conventions.md) over the rows it
    executed; ``sol``: the plant's :class:`~mcr_opt.solution.Solution`."""
    from ..replay.chain import path_errors

    steps, mean = path_errors(plant.frames, plant.design, plant.S, sol.path_points_m)
    if not steps:
        return f"plant: {len(plant.frames)} moves, no whole-link insertion reached"
    return (f"plant: {len(plant.frames)} moves, mean error {mean:.2f} mm over {len(steps)} steps "
            f"({', '.join(f'{e:.2f}' for e in steps)})")
