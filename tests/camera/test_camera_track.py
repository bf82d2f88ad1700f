"""The top-view camera (docs/camera.md): calibration against the rendered scene's own
camera, the tracker's centerline against the centerline that was rendered (the renderer
projects a 3-D outline through the scene's pose, intrinsics and distortion; it shares no
code with the tracker), every unreadable frame refused, and the two commands' files."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from mcr_opt.camera.calibrate import calibrate
from mcr_opt.camera.model import read_camera
from mcr_opt.camera.render import Degradations, Renderer, calibration_set, planar_centerline, random_centerline
from mcr_opt.camera.track import FrameTracker
from mcr_opt.cli import main
from mcr_opt.rig.closed_loop import resample_arcs

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def renderer():
    return Renderer()


@pytest.fixture(scope="module")
def calib(renderer):
    return calibration_set(renderer)


@pytest.fixture(scope="module")
def camera(calib):
    images, plane, ins = calib
    return calibrate(images, [f"view{k}" for k in range(len(images))], 9, 6, 4.0, plane, ins)


@pytest.fixture(scope="module")
def tracker(camera):
    return FrameTracker(camera)


def arc_errors(points, curve):
    truth = resample_arcs(curve, 1.0)
    n = min(len(truth), len(points))
    return np.linalg.norm(points[:n] - truth[:n], axis=1), len(truth)


def length(curve):
    return float(np.sum(np.linalg.norm(np.diff(curve, axis=0), axis=1)))


def test_calibration_recovers_the_scene(renderer, camera):
    """Pixel -> plane through the calibrated camera against the scene's exact camera, over
    the whole frame: within 0.03 mm (one pixel is 0.031 mm)."""
    exact = renderer.scene.camera_model()
    grid = np.stack(np.meshgrid(np.linspace(0, 2047, 24), np.linspace(0, 1535, 18)), -1).reshape(-1, 2)
    err = np.linalg.norm(camera.px_to_plane(grid) - exact.px_to_plane(grid), axis=1)
    assert err.max() < 0.03, err.max()
    assert camera.info["reprojection_rms_px"] < 0.5
    assert abs(camera.mm_per_px() - exact.mm_per_px()) < 1e-3


def test_camera_file_round_trip(camera, tmp_path):
    path = tmp_path / "camera.toml"
    camera.write(path)
    back = read_camera(path)
    uv = np.array([[100.0, 200.0], [1900.0, 1400.0], [1000.0, 700.0]])
    assert np.allclose(back.px_to_base(uv), camera.px_to_base(uv), atol=1e-6)
    assert back.plane == "xz" and back.image_size_px == (2048, 1536)


def test_centerline_accuracy_on_degraded_frames(renderer, tracker):
    """Random smooth shapes, random degradations (blur, noise, exposure, uneven light, glare
    on the phantom and the body, bubbles): median error <= 0.1 mm and 95th percentile
    <= 0.3 mm at the same arc; a frame is read right or refused, never read wrong."""
    rng = np.random.default_rng(7)
    errors, refused = [], 0
    for k in range(6):
        shape = random_centerline(rng, renderer.scene, (15, 45))
        res = tracker.track(renderer.frame(shape, degradations=Degradations.random(rng), seed=100 + k))
        if not res.ok:
            refused += 1
            continue
        e, n_true = arc_errors(res.points_mm, shape)
        assert e.max() < 0.5 and abs(res.length_mm - length(shape)) < 1.0, (k, e.max(), res.length_mm)
        assert abs(len(res.points_mm) - n_true) <= 1
        errors.append(e)
    assert refused <= 1
    e = np.concatenate(errors)
    assert np.median(e) <= 0.1 and np.percentile(e, 95) <= 0.3, (np.median(e), np.percentile(e, 95))


def test_points_are_points_v1(renderer, tracker):
    """Base frame, every 1 mm of arc from the insertion point, n = floor(length)."""
    shape = planar_centerline(lambda s: 0.04, 23.4)
    res = tracker.track(renderer.frame(shape, seed=3))
    assert res.ok and len(res.points_mm) == 23
    steps = np.linalg.norm(np.diff(np.vstack([[0, 0, 0], res.points_mm]), axis=0), axis=1)
    assert np.allclose(steps, 1.0, atol=0.02)  # chords of 1 mm arcs
    assert np.allclose(res.points_mm[:, 1], 0.0)


def test_nothing_inserted_reads_zero_points(renderer, tracker):
    path = planar_centerline(lambda s: 0.03, 30)
    res = tracker.track(renderer.frame(np.zeros((0, 3)), path_mm=path, seed=4))
    assert res.ok and res.points_mm.shape == (0, 3)


def _dark_blob(img, uv, radius):
    out = img.copy()
    cv2.circle(out, (int(uv[0]), int(uv[1])), radius, (30, 30, 30), -1, cv2.LINE_AA)
    return out


@pytest.mark.parametrize("case", ["dark", "overexposed", "occluded 3 mm", "occluded at the insertion point",
                                  "glare over the tip", "out of focus", "second dark object",
                                  "tip outside the view", "wrong size", "not 8-bit"])
def test_unreadable_frames_are_refused(renderer, tracker, case):
    shape = planar_centerline(lambda s: 0.035, 32)
    d = Degradations(glare_spots=2, glare_on_robot=0, bubbles=0)
    if case == "dark":
        img = renderer.frame(shape, degradations=Degradations(exposure=12))
    elif case == "overexposed":
        img = renderer.frame(shape, degradations=Degradations(exposure=900))
    elif case == "occluded 3 mm":
        img = renderer.frame(shape, degradations=Degradations(occlusions=((14.0, 3.0),)))
    elif case == "occluded at the insertion point":
        img = renderer.frame(shape, degradations=Degradations(occlusions=((0.0, 2.0),)))
    elif case == "glare over the tip":
        img = renderer.frame(shape, degradations=Degradations(tip_glare=True, glare_on_robot=0, bubbles=0))
    elif case == "out of focus":
        img = renderer.frame(shape, degradations=Degradations(blur_px=60))
    elif case == "second dark object":
        img = _dark_blob(renderer.frame(shape, degradations=d), renderer.scene.project([[-25.0, 0, 30.0]])[0], 70)
    elif case == "tip outside the view":
        img = renderer.frame(planar_centerline(lambda s: 0.0, 60), degradations=d)
    elif case == "wrong size":
        img = cv2.resize(renderer.frame(shape, degradations=d), (1024, 768))
    else:
        img = renderer.frame(shape, degradations=d).astype(np.uint16) * 256
    res = tracker.track(img)
    assert not res.ok and res.reason, (case, res.length_mm)


def test_camera_calibrate_and_track_commands(renderer, calib, tmp_path, capsys):
    images, plane, ins = calib
    paths = []
    for k, img in enumerate(images):
        paths.append(tmp_path / f"pattern{k}.png")
        cv2.imwrite(str(paths[-1]), img)
    plane_csv = tmp_path / "plane.csv"
    plane_csv.write_text("u_px,v_px,x_mm,y_mm,z_mm\n" + "".join(",".join(f"{v:.4f}" for v in row) + "\n"
                                                               for row in plane))
    cam = tmp_path / "camera.toml"
    code = main(["camera-calibrate", *map(str, paths), "--pattern", "checkerboard", "9x6", "--square-mm", "4",
                 "--plane-points", str(plane_csv), "--insertion-point-px", str(ins[0]), str(ins[1]), "-o", str(cam)])
    assert code == 0 and read_camera(cam).info["images_used"] == len(images)
    shape = planar_centerline(lambda s: -0.03, 27.5)
    good, bad = tmp_path / "f0.png", tmp_path / "f1.png"
    cv2.imwrite(str(good), renderer.frame(shape, seed=9))
    cv2.imwrite(str(bad), renderer.frame(shape, degradations=Degradations(exposure=10), seed=9))
    out = tmp_path / "points.csv"
    capsys.readouterr()
    assert main(["track", str(bad), str(good), "--camera", str(cam), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "frame 0" in err and "too dark" in err and "frame 1" not in err
    rows = np.loadtxt(out, delimiter=",", skiprows=1)
    assert out.read_text().startswith("frame,x_mm,y_mm,z_mm\n")
    assert set(rows[:, 0]) == {1} and len(rows) == 27
    e, _ = arc_errors(rows[:, 1:], shape)
    assert e.max() < 0.1
    # no frame readable: exit 2, one line
    assert main(["track", str(bad), "--camera", str(cam), "-o", str(tmp_path / "none.csv")]) == 2
    assert not (tmp_path / "none.csv").exists()


@pytest.mark.parametrize("pattern, square, key", [
    (["checkerboard", "9by6"], "4", "--pattern"),
    (["circles", "9x6"], "4", "--pattern"),
    (["checkerboard", "9x6"], "-1", "--square-mm"),
])
def test_camera_calibrate_bad_arguments(tmp_path, pattern, square, key):
    """Exit 2 and one line naming the option, before any image is read."""
    plane = tmp_path / "plane.csv"
    plane.write_text("u_px,v_px,x_mm,y_mm,z_mm\n0,0,0,0,0\n1,0,1,0,0\n0,1,0,0,1\n1,1,1,0,1\n")
    img = tmp_path / "p.png"
    cv2.imwrite(str(img), np.zeros((50, 50), np.uint8))
    argv = [sys.executable, "-m", "mcr_opt", "camera-calibrate", str(img), "--pattern", *pattern,
            "--square-mm", square, "--plane-points", str(plane), "--insertion-point-px", "1", "1",
            "-o", str(tmp_path / "c.toml")]
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2 and key in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_bad_plane_points_and_camera_file(tmp_path):
    plane = tmp_path / "plane.csv"
    plane.write_text("u_px,v_px,x_mm,y_mm,z_mm\n0,0,0,0,0\n1,0,1,0,0\n")
    img = tmp_path / "p.png"
    cv2.imwrite(str(img), np.zeros((50, 50), np.uint8))
    assert main(["camera-calibrate", str(img), "--pattern", "checkerboard", "9x6", "--square-mm", "4",
                 "--plane-points", str(plane), "--insertion-point-px", "1", "1", "-o", str(tmp_path / "c.toml")]) == 2
    cam = tmp_path / "camera.toml"
    cam.write_text('format = "mcr-opt/camera"\nversion = 1\nimage_size_px = [2048, 1536]\n')
    frame = tmp_path / "f.png"
    cv2.imwrite(str(frame), np.zeros((1536, 2048), np.uint8))
    assert main(["track", str(frame), "--camera", str(cam), "-o", str(tmp_path / "p.csv")]) == 2


def test_renderer_draws_the_body_to_scale(renderer):
    """Independent of the tracker: across a straight body along +z, with no degradations,
    the dark band is the robot's 2 mm wide (at half depth) in the scene's own scale."""
    shape = planar_centerline(lambda s: 0.0, 30)
    clean = Degradations(blur_px=0, noise=0, light_min=1.0, glare_spots=0, glare_on_robot=0, bubbles=0, channel=False)
    img = renderer.frame(shape, degradations=clean, colour=False).astype(float)
    u, v = renderer.scene.project([[0.0, 0.0, 15.0]])[0]
    left, right = renderer.scene.project([[-1.0, 0.0, 15.0], [1.0, 0.0, 15.0]])
    row = img[int(round(v)), :]
    level = 0.5 * (row.max() + row.min())
    dark = np.nonzero(row < level)[0]
    assert abs(dark.min() - left[0]) < 1.0 and abs(dark.max() - right[0]) < 1.0
    assert abs(u - 0.5 * (dark.min() + dark.max())) < 1.0
