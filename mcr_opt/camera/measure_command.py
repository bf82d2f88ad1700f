"""``mcr-opt measure FRAMES_OR_VIDEO --solution SOLUTION.json --camera CAMERA.toml -o OUT``
(docs/camera.md): the Fig. 8 error of a run from its frames, beside the design's prediction.

OUT is a folder holding ``measure.json`` (per design step: the frame, the measured error,
the predicted one, the link ends), ``points.csv`` (every readable frame's centerline,
``frame,x_mm,y_mm,z_mm``), ``overlay.png`` (the last step's frame with the desired path
and every step's measured shape drawn on it), ``shapes.png`` (the same in mm, as the
paper's Fig. 8) and ``report.txt``.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..fileio import OutputFolder, atomic_savefig, atomic_write_bytes, atomic_write_json, atomic_write_text

OWNED = ("measure.json", "points.csv", "overlay.png", "shapes.png", "report.txt")
COLOURS_BGR = [(40, 40, 230), (40, 160, 40), (230, 120, 20), (0, 200, 230), (200, 40, 200), (120, 120, 0),
               (0, 120, 255), (255, 0, 120)]


def add_arguments(parser) -> None:
    parser.add_argument("source", metavar="FRAMES_OR_VIDEO",
                        help="a folder of frames (name order) or a video file: one frame per schedule row "
                             "(the last len(schedule) frames; earlier ones are skipped)")
    parser.add_argument("--solution", required=True, metavar="SOLUTION.json", help="the design that was run")
    parser.add_argument("--camera", required=True, metavar="CAMERA.toml", help="written by mcr-opt camera-calibrate")
    parser.add_argument("-o", "--output", required=True, metavar="OUT", help="output folder")


def run(args) -> int:
    from ..solution import load_solution
    from .measure import measure
    from .model import read_camera
    from .sources import open_input
    from .track import FrameTracker
    from .track_command import points_csv

    sol = load_solution(args.solution)
    camera = read_camera(args.camera)
    predicted = sol.metrics.get("step_mean_error_mm")
    if not (isinstance(predicted, list) and all(isinstance(v, (int, float)) for v in predicted)):
        predicted = None
    folder = OutputFolder(args.output, owned=OWNED)
    source = open_input(args.source)
    try:
        result = measure(source.frames(), sol, FrameTracker(camera), predicted, str(args.source))
    finally:
        source.close()
    if not result.steps:
        raise InputError(args.solution, "schedule", "reaches no whole-link insertion (no design step to measure)")
    doc_out = {
        "format": "mcr-opt/measure", "version": 1, "solution": str(args.solution), "camera": str(args.camera),
        "source": str(args.source), "frames": result.frames_read + result.frames_refused, "frames_read": result.frames_read,
        "frames_refused": result.frames_refused,
        "mean_error_mm": None if np.isnan(result.mean_error_mm) else result.mean_error_mm,
        "predicted_mean_error_mm": None if predicted is None else float(np.mean(predicted)),
        "steps": [{"step": s.step, "row": s.row, "frame": s.frame, "insertion_m": s.insertion_m,
                   "error_mm": s.error_mm, "predicted_error_mm": s.predicted_error_mm, "refused": s.reason,
                   "link_ends_mm": None if s.link_ends_mm is None else s.link_ends_mm.tolist()}
                  for s in result.steps],
    }
    report = report_text(doc_out)
    with folder.staging() as tmp:
        atomic_write_json(tmp / "measure.json", doc_out)
        atomic_write_text(tmp / "points.csv", points_csv(result.tracked))
        atomic_write_bytes(tmp / "overlay.png", overlay_png(result, sol, camera))
        shapes_figure(result, sol, camera, tmp / "shapes.png")
        atomic_write_text(tmp / "report.txt", report)
    print(report, end="")
    return 0


def report_text(doc) -> str:
    lines = [f"measure: {doc['frames_read']} of {doc['frames']} frames read ({doc['source']})",
             f"{'step':>4}  {'frame':<24}{'measured mm':>12}{'predicted mm':>14}"]
    for s in doc["steps"]:
        meas = f"{s['error_mm']:.3f}" if s["error_mm"] is not None else "refused"
        pred = f"{s['predicted_error_mm']:.3f}" if s["predicted_error_mm"] is not None else "-"
        lines.append(f"{s['step']:>4}  {s['frame']:<24}{meas:>12}{pred:>14}"
                     + (f"  ({s['refused']})" if s["refused"] else ""))
    mean = doc["mean_error_mm"]
    pred = doc["predicted_mean_error_mm"]
    lines.append(f"mean  {'':<24}{'-' if mean is None else f'{mean:.3f}':>12}{'-' if pred is None else f'{pred:.3f}':>14}")
    return "\n".join(lines) + "\n"


def overlay_png(result, sol, camera) -> bytes:
    """The last design step's frame with the desired path (white) and each step's
    measured centerline (one colour per step) drawn in its pixels."""
    import cv2

    from .render import to_base_mm

    img = result.last_image
    img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else img[:, :, :3].copy()
    R0, o = np.asarray(sol.base_rotation, float), np.asarray(sol.base_origin_m, float)

    def px(world_mm):
        base = to_base_mm(np.asarray(world_mm, float) * 1e-3, o, R0)
        return np.round(camera.base_to_px(base) * 16).astype(np.int32).reshape(-1, 1, 2)

    if sol.path_points_m is not None:
        path = np.asarray(sol.path_points_m, float) * 1e3
        cv2.polylines(img, [px(path)], False, (255, 255, 255), 3, cv2.LINE_AA, shift=4)
        for p in px(path):
            cv2.circle(img, tuple(int(v) for v in p[0]), 12 * 16, (255, 255, 255), 3, cv2.LINE_AA, shift=4)
    for s in result.steps:
        if s.curve_mm is None:
            continue
        colour = COLOURS_BGR[(s.step - 1) % len(COLOURS_BGR)]
        cv2.polylines(img, [px(s.curve_mm)], False, colour, 3, cv2.LINE_AA, shift=4)
        if s.link_ends_mm is not None:
            for p in px(s.link_ends_mm):
                cv2.circle(img, tuple(int(v) for v in p[0]), 6 * 16, colour, -1, cv2.LINE_AA, shift=4)
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def shapes_figure(result, sol, camera, path) -> None:
    """Desired path and measured shapes per step in the plane (mm), as the paper's Fig. 8."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a, b, _ = camera.axes  # the phantom plane's two axes (x and z for "xz")
    fig, ax = plt.subplots(figsize=(6, 5))
    if sol.path_points_m is not None:
        p = np.asarray(sol.path_points_m) * 1e3
        ax.plot(p[:, a], p[:, b], "k--o", lw=1.5, ms=5, label="desired path")
    cmap = plt.get_cmap("viridis")
    n = max(s.step for s in result.steps)
    for s in result.steps:
        if s.curve_mm is None:
            continue
        c = cmap((s.step - 1) / max(n - 1, 1))
        label = f"step {s.step}: {s.error_mm:.2f} mm" if s.error_mm is not None else f"step {s.step}"
        ax.plot(s.curve_mm[:, a], s.curve_mm[:, b], color=c, lw=2, label=label)
        if s.link_ends_mm is not None:
            ax.plot(s.link_ends_mm[:, a], s.link_ends_mm[:, b], "o", color=c, ms=4)
    ax.set_xlabel(f"{camera.plane[0]} [mm]")
    ax.set_ylabel(f"{camera.plane[1]} [mm]")
    ax.set_aspect("equal")
    ax.set_title(f"measured shapes (mean error {result.mean_error_mm:.2f} mm)")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)
    plt.close(fig)
