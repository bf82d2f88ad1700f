"""``mcr-opt measure`` (docs/camera.md): the Fig. 8 error measured from rendered frames of a
replayed run against the replay's own metric (the replay's centerline is what was drawn)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from mcr_opt.camera.render import Degradations, Renderer, replay_centerline_mm
from mcr_opt.cli import main
from mcr_opt.replay.chain import design_from_solution, replay
from mcr_opt.solution import load_solution


def coarse_solution(tmp_path: Path) -> Path:
    """A 3-link planar robot bending in the x-z plane, rows every 2.5 mm (few frames to render)."""
    l, n = 0.01, 3
    k = [[3.93e-5, 3.93e-5, 1.57e-3]] * n
    m = [[0.0, 0.0, 2.0e-3], [1.0e-3, 0.0, 1.5e-3], [1.8e-3, 0.0, 0.8e-3]]
    rows = [{"insertion_m": 0.0025 * (r + 1), "field_T": [0.004 + 0.0003 * r, 0.0, 0.006]} for r in range(12)]
    doc = {"format": "mcr-opt/solution", "version": 1, "problem": "coarse",
           "base_frame": {"origin_m": [0, 0, 0], "rotation": np.eye(3).tolist()},
           "robot": {"n_links": n, "link_length_m": l, "joint_stiffness_Nm_per_rad": k, "magnetization_Am2": m},
           "path": {"link_points_m": [[0, 0, 0], [0, 0, 0.01], [0.003, 0, 0.0195], [0.009, 0, 0.027]]},
           "insertion": {"increment_m": 0.0025, "rate_hz": 2.0}, "schedule": rows,
           "metrics": {"step_mean_error_mm": [0.1, 0.2, 0.3]}}
    path = tmp_path / "coarse.json"
    path.write_text(json.dumps(doc))
    return path


def test_measure_reproduces_the_replay(tmp_path):
    from mcr_opt.camera.render import calibration_set
    from mcr_opt.camera.calibrate import calibrate

    sol_path = coarse_solution(tmp_path)
    sol = load_solution(sol_path)
    design, schedule, path = design_from_solution(sol)
    rep = replay(design, schedule, path_points_m=path)
    assert len(rep.step_mean_error_mm) == 3
    renderer = Renderer()
    images, plane, ins = calibration_set(renderer)
    camera = calibrate(images, [str(k) for k in range(len(images))], 9, 6, 4.0, plane, ins)
    cam = tmp_path / "camera.toml"
    camera.write(cam)
    frames = tmp_path / "frames"
    frames.mkdir()
    rng = np.random.default_rng(3)
    for r, f in enumerate(rep.frames):
        img = renderer.frame(replay_centerline_mm(f, design), path_mm=np.asarray(path) * 1e3,
                             degradations=Degradations.random(rng), seed=r)
        cv2.imwrite(str(frames / f"frame_{r:04d}.png"), img)
    out = tmp_path / "measured"
    assert main(["measure", str(frames), "--solution", str(sol_path), "--camera", str(cam), "-o", str(out)]) == 0
    doc = json.loads((out / "measure.json").read_text())
    measured = [s["error_mm"] for s in doc["steps"]]
    assert None not in measured
    assert np.allclose(measured, rep.step_mean_error_mm, atol=0.1), (measured, rep.step_mean_error_mm)
    assert abs(doc["mean_error_mm"] - rep.mean_spatial_error_mm) <= 0.1
    assert [s["predicted_error_mm"] for s in doc["steps"]] == [0.1, 0.2, 0.3]
    for name in ("points.csv", "overlay.png", "shapes.png", "report.txt"):
        assert (out / name).stat().st_size > 0
    assert cv2.imread(str(out / "overlay.png")).shape == (1536, 2048, 3)
    # the same run as a video (Motion-JPEG), read one frame at a time
    video = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 2, (2048, 1536))
    for png in sorted(frames.glob("*.png")):
        writer.write(cv2.imread(str(png)))
    writer.release()
    out_v = tmp_path / "measured-video"
    assert main(["measure", str(video), "--solution", str(sol_path), "--camera", str(cam), "-o", str(out_v)]) == 0
    doc_v = json.loads((out_v / "measure.json").read_text())
    assert np.allclose([s["error_mm"] for s in doc_v["steps"]], rep.step_mean_error_mm, atol=0.1)


def test_measure_needs_one_frame_per_row(tmp_path):
    sol_path = coarse_solution(tmp_path)
    renderer = Renderer()
    cam = tmp_path / "camera.toml"
    renderer.scene.camera_model().write(cam)
    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "a.png"), np.full((1536, 2048), 200, np.uint8))
    assert main(["measure", str(frames), "--solution", str(sol_path), "--camera", str(cam),
                 "-o", str(tmp_path / "out")]) == 2
    assert main(["measure", str(tmp_path / "missing"), "--solution", str(sol_path), "--camera", str(cam),
                 "-o", str(tmp_path / "out")]) == 2
