"""Accuracy, refusals and speed of ``mcr-opt track`` on rendered frames (docs/camera.md).

A camera calibrated from rendered checkerboard views (``camera-calibrate``'s code path),
then N frames at the paper's resolution (2048 x 1536, ~0.031 mm/px) of random smooth
planar shapes 8-50 mm long, each with random degradations (blur, noise, exposure, uneven
light, glare on the phantom and on the body, bubbles over the body; seeded): the error of
each tracked point against the rendered centerline at the same arc (every 1 mm), and the
time of ``FrameTracker.track`` on one core. Then frames that must be refused (dark,
overexposed, a 3 mm occlusion, glare over the tip, out of focus, a second dark object, the
tip outside the view). Writes benchmarks/results/camera_accuracy.json.

    python benchmarks/camera_accuracy.py [--frames 100] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from mcr_opt.camera.calibrate import calibrate  # noqa: E402
from mcr_opt.camera.render import Degradations, Renderer, calibration_set, random_centerline  # noqa: E402
from mcr_opt.camera.track import FrameTracker  # noqa: E402
from mcr_opt.rig.closed_loop import resample_arcs  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def calibrated(renderer):
    images, plane, ins = calibration_set(renderer)
    return calibrate(images, [f"view{k}" for k in range(len(images))], 9, 6, 4.0, plane, ins)


def arc_errors(result, truth_curve):
    """Distances of tracked points to the rendered centerline's points at the same arcs."""
    truth = resample_arcs(truth_curve, 1.0)
    n = min(len(truth), len(result.points_mm))
    return np.linalg.norm(result.points_mm[:n] - truth[:n], axis=1), len(truth)


def wrong(result, truth_curve) -> bool:
    """A read that is not the rendered shape: a point off by more than 0.5 mm, or a
    length off by more than 1 mm."""
    e, n_true = arc_errors(result, truth_curve)
    length = float(np.sum(np.linalg.norm(np.diff(truth_curve, axis=0), axis=1)))
    return bool(e.max(initial=0) > 0.5 or abs(result.length_mm - length) > 1.0)


def unreadable_cases(renderer, rng):
    """(label, frame) pairs a tracker must refuse."""
    shape = random_centerline(rng, renderer.scene, (30, 40))
    d = Degradations(glare_spots=2, glare_on_robot=0, bubbles=0)
    frames = [
        ("lens cap on (dark)", renderer.frame(shape, degradations=Degradations(exposure=12), seed=1)),
        ("overexposed", renderer.frame(shape, degradations=Degradations(exposure=900), seed=2)),
        ("3 mm of the body occluded", renderer.frame(shape, degradations=Degradations(occlusions=((15.0, 3.0),)),
                                                     seed=3)),
        ("glare over the tip", renderer.frame(shape, degradations=Degradations(tip_glare=True, glare_on_robot=0,
                                                                              bubbles=0), seed=4)),
        ("out of focus", renderer.frame(shape, degradations=Degradations(blur_px=60.0), seed=5)),
        ("insertion point occluded", renderer.frame(shape, degradations=Degradations(occlusions=((0.0, 2.0),)),
                                                    seed=8)),
    ]
    img = renderer.frame(shape, degradations=d, seed=6)
    import cv2

    u, v = renderer.scene.project([[-25.0, 0, 30.0]])[0]
    cv2.circle(img, (int(u), int(v)), 70, (30, 30, 30), -1, cv2.LINE_AA)
    frames.append(("a second dark object", img))
    long = random_centerline(rng, renderer.scene, (30, 40))
    far = np.vstack([long, long[-1] + (long[-1] - long[-2]) / np.linalg.norm(long[-1] - long[-2])
                     * np.arange(1, 601)[:, None] * 0.1])
    frames.append(("the tip outside the view", renderer.frame(far, degradations=d, seed=7)))
    return frames


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "camera_accuracy.json"))
    args = ap.parse_args(argv)
    import cv2

    cv2.setNumThreads(1)
    renderer = Renderer()
    camera = calibrated(renderer)
    tracker = FrameTracker(camera)
    rng = np.random.default_rng(args.seed)
    errors, times, refused, wrong_reads = [], [], [], 0
    tracker.track(renderer.frame(random_centerline(rng, renderer.scene), seed=0))  # warm-up (imports)
    for k in range(args.frames):
        shape = random_centerline(rng, renderer.scene)
        img = renderer.frame(shape, degradations=Degradations.random(rng), seed=1000 + k)
        t0 = time.perf_counter()
        res = tracker.track(img)
        times.append(time.perf_counter() - t0)
        if not res.ok:
            refused.append(res.reason)
            continue
        if wrong(res, shape):
            wrong_reads += 1
        errors.append(arc_errors(res, shape)[0])
    e = np.concatenate(errors) if errors else np.zeros(0)
    bad = [(label, tracker.track(img)) for label, img in unreadable_cases(renderer, rng)]
    out = {
        "machine": platform.platform(), "python": platform.python_version(), "opencv": cv2.__version__,
        "load_average_1min": os.getloadavg()[0],  # other work on the machine slows the timing
        "frames": args.frames, "seed": args.seed, "image_px": list(camera.image_size_px),
        "mm_per_px": camera.mm_per_px(),
        "calibration": camera.info,
        "read": len(errors), "refused": len(refused), "refusal_reasons": refused, "wrong_reads": wrong_reads,
        "points": int(len(e)),
        "error_median_mm": float(np.median(e)), "error_p95_mm": float(np.percentile(e, 95)),
        "error_max_mm": float(e.max()),
        "track_ms_median": 1e3 * float(np.median(times)), "track_ms_p95": 1e3 * float(np.percentile(times, 95)),
        "unreadable": [{"case": label, "refused": not r.ok, "reason": r.reason} for label, r in bad],
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"{len(errors)}/{args.frames} read, {len(refused)} refused, {wrong_reads} wrong; error median "
          f"{out['error_median_mm']:.4f} mm, p95 {out['error_p95_mm']:.4f} mm, max {out['error_max_mm']:.3f} mm; "
          f"track {out['track_ms_median']:.1f} ms median ({out['track_ms_p95']:.1f} p95) on one core")
    for row in out["unreadable"]:
        print(f"  {row['case']}: {'refused: ' + row['reason'] if row['refused'] else 'READ (wrong)'}")
    return 0 if wrong_reads == 0 and all(r["refused"] for r in out["unreadable"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
