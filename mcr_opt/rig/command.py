"""``mcr-opt run SOLUTION.json --rig RIG.toml [--log RUN.jsonl] [--dry-run]`` (docs/rig.md).

Exit 0 when the whole schedule ran; 2 when the solution or rig file is bad, the
schedule breaks a limit or the log path is one of the inputs (nothing is sent); 1 on a
rig fault (including a run log that cannot be written); 128 + signal number when stopped
by a signal (SIGINT 130, SIGTERM 143, SIGHUP 129, ...; docs/rig.md "Safety"). The coils
are zeroed and off in every case.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import refuse_overwrite
from ..solution import robot_fingerprint
from .config import read_rig, read_schedule
from .runner import Runner, RunLog, dry_run, dwell_rows, serial_links


def add_arguments(parser) -> None:
    parser.add_argument("solution", metavar="SOLUTION.json", help="solution whose schedule to run")
    parser.add_argument("--rig", required=True, metavar="RIG.toml", help="ports, protocols, coil and limits")
    parser.add_argument("--log", metavar="RUN.jsonl",
                        help="JSON Lines run log, appended (default: OUTDIR.run.jsonl for OUTDIR/solution.json, "
                             "else <solution stem>.run.jsonl, in the current folder)")
    parser.add_argument("--dry-run", action="store_true",
                        help="check the limits and print the exact command stream; open no port")
    parser.add_argument("--closed-loop", action="store_true",
                        help="correct every row's field from the tracker's measured shape (needs [tracker]; "
                             "docs/closed_loop.md)")
    parser.add_argument("--observe", action="store_true",
                        help="stream the schedule open loop and log the tracker's frame at every row and after "
                             "the last one, for `mcr-opt identify` (needs [tracker]; the field is never "
                             "corrected; docs/as_built.md)")
    parser.add_argument("--retract", action="store_true",
                        help="after the schedule, run the solution's designed retraction (`retraction`, "
                             "from `mcr-opt solve --retract`): field first, then withdraw, every row "
                             "(docs/rig.md, Retraction)")


def default_log_path(solution) -> Path:
    """``<folder>.run.jsonl`` for ``<folder>/solution.json`` (else ``<stem>.run.jsonl``), in
    the current folder: never inside the solve's OUTDIR, which the next ``solve -o`` replaces
    as a whole and would refuse with a foreign file in it."""
    solution = Path(solution)
    name = solution.resolve().parent.name if solution.stem == "solution" else solution.stem
    return Path(f"{name or 'solution'}.run.jsonl")


def run(args) -> int:
    rig = read_rig(args.rig)
    retract = bool(getattr(args, "retract", False))
    if retract and args.closed_loop:
        raise InputError("--retract", None, "cannot be combined with --closed-loop (the closed loop "
                         "follows the insertion only)")
    observe = bool(getattr(args, "observe", False))
    if observe and (args.closed_loop or retract):
        raise InputError("--observe", None, "runs open loop on the insertion: not with --closed-loop or --retract")
    if observe and rig.tracker is None:
        raise InputError(args.rig, "tracker", "is required for --observe (the frames are what is observed)")
    from ..fileio import read_json
    from ..solution import FORMAT, VERSION

    document = read_json(args.solution, FORMAT, VERSION)  # read once: the schedule and the closed loop's model
    rows = read_schedule(args.solution, rig, retract=retract, document=document)  # every limit checked before any port opens
    currents = np.abs([r.currents_A for r in rows]).max(axis=0)
    fields = np.abs([r.field_T for r in rows]).max(axis=0) * 1e3
    back = sum(r.key.startswith("retraction") for r in rows)
    summary = (f"{len(rows)} rows{f' ({len(rows) - back} in, {back} out)' if back else ''} at {rig.rate_hz:g} Hz ({len(rows) / rig.rate_hz:.1f} s); limits OK: "
               f"max |B| {np.round(fields, 3).tolist()} mT of {rig.max_field_mT.tolist()}, "
               f"max |I| {np.round(currents, 3).tolist()} A of {rig.max_current_A.tolist()}")
    dwell = dwell_rows(rows)
    if dwell:  # [timing] allow_dwell: rows held longer than a period, because their change needs it
        summary += "; dwell added at rows " + ", ".join(f"{d['row']} (+{d['dwell_s']:g} s, {d['why']})" for d in dwell)
    controller = closed_loop_controller(args.solution, rig, rows, document) if args.closed_loop else None
    if args.dry_run:
        print(f"# mcr-opt run --dry-run {args.solution} --rig {args.rig}")
        print(f"# {summary}")
        print("# nothing is sent and no port is opened; replies come from simulated instruments")
        outcome = dry_run(rig, rows, sys.stdout, controller)
        if outcome.status != "completed":
            print(f"mcr-opt run: dry run failed: {outcome.reason}", file=sys.stderr)
        return outcome.exit_code

    log_path = Path(args.log) if args.log else default_log_path(args.solution)
    # The log is appended to: a log path that is the solution or the rig file would
    # corrupt an input (and the next run would refuse it). Same check as every writer.
    refuse_overwrite(log_path, args.solution, args.rig, rig.coil_file, option="--log")
    try:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        log = RunLog(log_path)
    except OSError as exc:
        raise InputError(log_path, None, f"cannot open the run log: {exc.strerror or exc}") from None
    _say(f"mcr-opt run: {summary}; log {log_path}", sys.stdout)
    try:
        outcome = Runner(rig, rows, serial_links(rig), log=log, controller=controller,
                         meta={"solution": str(args.solution), "rig": str(args.rig),
                               "closed_loop": bool(args.closed_loop), "retract": retract, "observe": observe,
                               "robot": robot_fingerprint(document), "steps_per_mm": rig.steps_per_mm}).run()
    finally:
        log.close()
    coils = shutdown_summary(outcome.shutdown)
    log_note = f"log {log_path}" if not (outcome.log_error or log.broken) else \
        f"log {log_path} incomplete ({outcome.log_error or log.broken})"
    loop = ""
    if outcome.closed_loop:  # the rows that really were closed loop (docs/closed_loop.md)
        c = outcome.closed_loop
        loop = f" ({c['closed_loop_rows']} closed loop, {c['open_loop_rows']} open loop)"
    if outcome.status == "completed" and not log.broken:
        _say(f"mcr-opt run: {outcome.rows_done} rows done{loop}, {coils}", sys.stdout)
    else:
        at = "" if outcome.row_in_progress is None else f" at row {outcome.row_in_progress}"
        _say(f"mcr-opt run: {outcome.status}{at} after {outcome.rows_done} rows: {outcome.reason}; "
             f"{coils}; {log_note}", sys.stderr)
        if outcome.status == "completed":  # every row ran, but the log lost its tail
            return 1
    return outcome.exit_code


def closed_loop_controller(solution_path, rig, rows, document=None):
    """The estimator/controller of ``--closed-loop`` for this solution and rig, built
    before any port opens (it replays the schedule once for its reference shapes);
    ``document``: the solution file's JSON object, when read already."""
    from ..replay.chain import design_from_solution
    from ..solution import load_solution, solution_from_document
    from .closed_loop import ClosedLoopController
    from .config import check_currents, check_field

    if rig.tracker is None:
        raise InputError(rig.file, "tracker", "--closed-loop needs a [tracker] table (docs/rig.md)")
    sol = load_solution(solution_path) if document is None else solution_from_document(document, solution_path)
    design = design_from_solution(sol)[0]  # with the solution's weight, as simulate replays it

    def allowed(field_T) -> bool:  # the same checks the runner applies before the wire
        field_mT = np.asarray(field_T, dtype=float) * 1e3
        if not np.all(np.isfinite(field_mT)) or check_field(field_mT, rig):
            return False
        return check_currents(rig.coil.currents_A(field_mT), rig) is None

    return ClosedLoopController(design, [(r.insertion_m, r.field_T) for r in rows],
                                max_field_T=rig.max_field_mT * 1e-3, allowed=allowed,
                                max_step_T=rig.max_correction_step_mT * 1e-3, path_points_m=sol.path_points_m,
                                frame_check=robot_frame_check(design, rig))


def robot_frame_check(design, rig):
    """The closed loop's judge of frames against the robot (docs/closed_loop.md): the
    strongest field is the coil limits' (their vector's magnitude)."""
    from .frame_judge import RobotFrameCheck, max_curvature_per_mm

    p = rig.tracker_policy
    kappa = max_curvature_per_mm(design, float(np.linalg.norm(rig.max_field_mT)) * 1e-3)
    return RobotFrameCheck(kappa, trust_radius_mm=p.trust_radius_mm, frozen_motion_mm=p.frozen_motion_mm,
                           curvature_margin=p.curvature_margin)


def shutdown_summary(shutdown: dict) -> str:
    """What the shutdown achieved, for the one line: a device never opened was never
    switched on, so it does not make the shutdown incomplete."""
    failed = "; ".join(f"{k}: {v}" for k, v in shutdown.items() if v not in ("ok", "not opened"))
    if failed:
        return f"shutdown incomplete ({failed})"
    if shutdown and all(v == "not opened" for v in shutdown.values()):
        return "no port was opened, no current sent"
    return "coils zeroed and off"


def _say(line: str, stream) -> None:
    """Print one line where the user may no longer be: after SIGHUP the terminal is gone
    (EIO), a closed pipe gives EPIPE, and a background run writing to its terminal gets
    SIGTTOU. None of that may turn a safe stop into a traceback or a hang: the line is
    dropped, and the stream replaced by /dev/null so that the interpreter's flush at exit
    cannot fail either (the run log has the whole story)."""
    ttou = getattr(signal, "SIGTTOU", None)
    previous = None
    try:
        if ttou is not None:
            previous = signal.signal(ttou, signal.SIG_IGN)
    except ValueError:  # not the main thread: leave the signal alone
        ttou = None
    try:
        print(line, file=stream, flush=True)
    except (OSError, ValueError):
        devnull = open(os.devnull, "w", encoding="utf-8")
        if stream is sys.stdout:
            sys.stdout = devnull
        else:
            sys.stderr = devnull
    finally:
        if ttou is not None:
            signal.signal(ttou, previous if previous is not None else signal.SIG_DFL)
