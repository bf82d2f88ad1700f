"""The ``camera`` tracker protocol (docs/camera.md): points-v1 answers from a folder of
frames, its refusals as ERR, the rig file that names it, and ``rig-sim --camera``: the closed
loop with the camera in it against the same loop with the points-v1 tracker."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from mcr_opt.camera.render import Degradations, Renderer, Scene, planar_centerline
from mcr_opt.camera.rigsim import CameraSim
from mcr_opt.cli import main
from mcr_opt.rig.camera_tracker import CameraTracker
from mcr_opt.rig.closed_loop import resample_arcs
from mcr_opt.rig.config import read_rig
from mcr_opt.rig.protocols import TRACKER_PROTOCOLS
from mcr_opt.rig.instrument_sims import Plant, SimulatedRig
from mcr_opt.rig_conditions import RigCondition
from small_solutions import design_of, small_solution


@pytest.fixture(scope="module")
def renderer():
    return Renderer()


def _device(folder, camera_file):
    class Dev:
        name, port, options = "tracker", str(folder), {"camera": str(camera_file)}
    return Dev


def test_camera_tracker_answers_points_v1(renderer, tmp_path):
    assert TRACKER_PROTOCOLS["camera"] is CameraTracker
    cam = tmp_path / "camera.toml"
    renderer.scene.camera_model().write(cam)
    frames = tmp_path / "frames"
    frames.mkdir()
    link = CameraTracker.open_link(_device(frames, cam), 5.0)
    tracker = CameraTracker(link)
    points, reason = tracker.read_points()
    assert points is None and "no frame" in reason  # an empty folder: ERR, not a shape
    shape = planar_centerline(lambda s: 0.03, 21.5)
    cv2.imwrite(str(frames / "frame_000000.png"), renderer.frame(shape, seed=1))
    points, reason = tracker.read_points()
    assert reason is None and points.shape == (21, 3)
    assert np.abs(points - resample_arcs(shape, 1.0)[:21]).max() < 0.1
    assert tracker.last_timestamp == pytest.approx((frames / "frame_000000.png").stat().st_mtime)
    # the newest frame (name order) is the one read; an unreadable one is ERR with the reason
    cv2.imwrite(str(frames / "frame_000001.png"), renderer.frame(shape, degradations=Degradations(exposure=10)))
    points, reason = tracker.read_points()
    assert points is None and "too dark" in reason
    link.close()


def test_rig_file_names_the_camera(renderer, tmp_path, capsys):
    """The rig file's camera is checked on reading (exit 2 naming the key), its path
    relative to the rig file."""
    (tmp_path / "c.toml").write_text(renderer.scene.camera_model().to_toml())
    rig = tmp_path / "rig.toml"
    text = SimulatedRig().rig_toml() + '\n[tracker]\nport = "frames"\nprotocol = "camera"\n[tracker.options]\ncamera = "c.toml"\n'
    rig.write_text(text)
    cfg = read_rig(rig)
    assert cfg.tracker.protocol is CameraTracker and cfg.tracker.options == {"camera": str(tmp_path / "c.toml")}
    for bad, key in (('camera = "c.toml"\nfps = 3', "tracker.options.fps"), ('camera = "missing.toml"', "missing.toml"),
                     ('camera = "c.toml"\nmax_frame_age_s = -1', "tracker.options.max_frame_age_s")):
        rig.write_text(text.replace('camera = "c.toml"', bad))
        capsys.readouterr()
        assert main(["run", "nonexistent.json", "--rig", str(rig)]) == 2
        err = capsys.readouterr().err
        assert key in err and len(err.strip().splitlines()) == 1, err


def _plant_error(plant, sol_path):
    """Mean distance [mm] of the plant's shape after every row from the design's nominal replay."""
    from mcr_opt.replay.chain import replay

    design, loaded = design_of(sol_path)
    nominal = replay(design, loaded.schedule, 10).frames
    frames = plant.frames[1:]  # the first move is the runner's G0 A0 probe
    return 1e3 * float(np.mean([np.mean(np.linalg.norm(a.points_m - b.points_m, axis=1))
                                for a, b in zip(frames, nominal)]))


def test_closed_loop_with_the_camera_matches_points_v1(tmp_path):
    """The small planar robot under 0.5 mT out of plane and 10 % stiffer, closed loop on
    rig-sim: once with an exact points-v1 tracker, once with the rendered camera and the
    tracker; the plant's error of the two runs within 0.1 mm, every camera row measured."""
    sol = small_solution(tmp_path)
    condition = RigCondition(field_offset_T=(0.0, 5e-4, 0.0), stiffness_scale=1.1)
    errors, logs = {}, {}
    for kind in ("points-v1", "camera"):
        design, _ = design_of(sol)
        plant = Plant(design, np.eye(3) * 2.0, np.zeros(3), 200, condition)
        # a half-size sensor (0.063 mm/px) keeps the rehearsal quick: 20 rows at 2 Hz
        small = Renderer(Scene(image_size_px=(1024, 768), focal_px=5072.5, principal_px=(515.5, 385.5)))
        camera = CameraSim(tmp_path / "frames", tmp_path / "camera.toml", renderer=small) if kind == "camera" else None
        if camera is not None:
            camera.prepare()
        with SimulatedRig(plant=plant, tracker_noise_mm=0.0, camera=camera) as sim:
            rig = tmp_path / f"rig-{kind}.toml"
            # a rendered frame takes ~0.05 s, on a loaded machine up to 0.3 s (a row then
            # ran 0.3 s late at 4 Hz): the camera at the rig's 2 Hz and a budget of nearly the
            # period, so the test measures the loop, not the machine's load; the exact tracker
            # renders nothing and runs at the closed-loop tests' 5 Hz (test_rig_closed_loop.py):
            # the plant is quasi-static, so its error does not depend on the rate
            rate_hz, budget_s = (2.0, 0.45) if kind == "camera" else (5.0, 0.19)
            rig.write_text(sim.rig_toml(rate_hz=rate_hz, reply_timeout_s=1.0, tracker_keys={"answer_budget_s": budget_s}))
            log = tmp_path / f"run-{kind}.jsonl"
            assert main(["run", str(sol), "--rig", str(rig), "--log", str(log), "--closed-loop"]) == 0
            sim.settle()
        errors[kind] = _plant_error(plant, sol)
        logs[kind] = [json.loads(line) for line in log.read_text().splitlines()]
    rows = [e for e in logs["camera"] if e["event"] == "row"]
    assert len(rows) == 20 and all(e["measured_points_mm"] is not None for e in rows)
    assert all("measured_at" in e for e in rows)
    assert len(rows[10]["measured_points_mm"]) == 10
    assert abs(errors["camera"] - errors["points-v1"]) <= 0.1, errors


def test_rig_sim_camera_command(tmp_path):
    """rig-sim --camera: a calibrated camera file, a first frame (nothing inserted), and a
    rig file whose tracker is that camera; without --plant it is refused."""
    import subprocess
    import sys

    sol = small_solution(tmp_path)
    out = tmp_path / "rig.toml"
    base = [sys.executable, "-m", "mcr_opt", "rig-sim", "--out", str(out), "--duration", "0.5"]
    proc = subprocess.run(base + ["--plant", str(sol), "--camera"], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    cfg = read_rig(out)
    assert cfg.tracker.protocol is CameraTracker
    frames = tmp_path / "rig-frames"
    assert Path(cfg.tracker.port) == frames.resolve() and (frames / "frame_000000.png").exists()
    assert (tmp_path / "rig-camera.toml").exists() and "camera: 1 frames" in proc.stdout
    proc = subprocess.run(base + ["--camera"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--camera" in proc.stderr
