"""The ``mcr-opt`` command: a thin dispatcher over the package's rooms.

Each subcommand lives in its own module, which provides ``add_arguments(parser)`` and
``run(args) -> int``; only the module of the command being run is imported, so start-up
stays fast and one room's heavy imports (cvxpy, scipy) never slow another's. Bad input
(:class:`InputError`) prints one line and exits 2 (docs/file-formats.md, errors); an output refused by its
writer (:class:`OutputError`, e.g. a NaN bound for a JSON file) prints one line and exits 1;
running out of memory prints one line and exits 1; any other failure prints one line and
exits 1 (set MCR_OPT_DEBUG=1 for the traceback).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from .errors import InputError, OutputError

# name -> (module, one-line help)
COMMANDS = {
    "solve": ("mcr_opt.design.command", "design magnetization and fields for a problem file"),
    "simulate": ("mcr_opt.replay.command", "replay a solution's schedule quasi-statically"),
    "plan": ("mcr_opt.planning.command", "turn a duct centerline into joint angles"),
    "calibrate": ("mcr_opt.calibration.command", "fit pseudo-moduli from ramp data (Eq. 4)"),
    "run": ("mcr_opt.rig.command", "stream a solution to the coil supplies and inserter"),
    "coil-fit": ("mcr_opt.rig.coil_fit_command", "fit the coil mT/A matrix from teslameter data"),
    "rig-sim": ("mcr_opt.rig.simulator_command", "simulated rig on pseudo-terminals for rehearsal"),
    "sweep": ("mcr_opt.sweep.command", "design-space study as many solves on Dask"),
    "robustness": ("mcr_opt.robustness.command", "replay a solution under rig-error scenarios and Monte-Carlo draws"),
    "camera-calibrate": ("mcr_opt.camera.calibrate_command", "camera intrinsics, distortion and phantom plane"),
    "track": ("mcr_opt.camera.track_command", "the robot's centerline from top-view frames"),
    "measure": ("mcr_opt.camera.measure_command", "the Fig. 8 error of a run from its frames"),
    "centerline": ("mcr_opt.anatomy.centerline_command", "a duct surface's centerline and radius between two points"),
    "phantom": ("mcr_opt.anatomy.phantom_command", "a printable mold (STL) of a problem's lumen"),
    "view": ("mcr_opt.view.command", "a self-contained 3-D HTML page of the insertion, row by row"),
    "identify": ("mcr_opt.as_built.identify_command", "the robot as built, fitted to the frames of its runs"),
    "characterize": ("mcr_opt.as_built.characterize_command", "a schedule that makes the robot as built identifiable"),
    "tray": ("mcr_opt.as_built.tray_command", "the magnetizing tray that holds each link at its designed angle"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own exit code 2 is right; keep its one line
        self.print_usage(sys.stderr)
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; only ``command``'s module is imported (start-up stays fast)."""
    parser = _Parser(prog="mcr-opt", description="Design, verify and drive braided magnetic soft continuum robots.")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"mcr-opt {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module_name)
        if name == command:
            importlib.import_module(module_name).add_arguments(p)
    return parser


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(command if command in COMMANDS else None)
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    module = importlib.import_module(args._module)
    try:
        return int(module.run(args) or 0)
    except InputError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except OutputError as exc:
        print(f"mcr-opt {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except MemoryError:
        if os.environ.get("MCR_OPT_DEBUG"):
            raise
        print(f"mcr-opt {args.command}: error: out of memory", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("mcr-opt: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - one line, never a traceback, unless asked
        if os.environ.get("MCR_OPT_DEBUG"):
            raise
        print(f"mcr-opt {args.command}: error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
