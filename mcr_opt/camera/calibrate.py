"""Camera calibration: intrinsics and distortion from a checkerboard, the plane from marked points.

Zhang's method as OpenCV implements it (``findChessboardCornersSB``, which finds the
corners to a fraction of a pixel, then ``calibrateCamera``; k3 is held at zero, which a
35 mm lens does not need and a narrow view cannot separate from k1 and k2). The phantom's
plane is then fixed by points marked in a frame with known base-frame coordinates
(PLANE.csv): undistorted with the intrinsics just found, they give the plane's homography
by a least-squares fit (all points, no outlier rejection: a lab marks few points, with care).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import data_lines, read_text
from .model import AXIS_INDEX, PLANES, CameraModel

PLANE_COLUMNS = ("u_px", "v_px", "x_mm", "y_mm", "z_mm")


def read_image(path, *, grey: bool = False):
    """An image file as a numpy array (BGR or grey); InputError if it cannot be decoded."""
    import cv2

    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, "file not found")
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE if grey else cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(path, None, "not an image OpenCV can read")
    if img.dtype != np.uint8:
        img = cv2.convertScaleAbs(img, alpha=255.0 / max(float(img.max()), 1.0))
    return img


def read_plane_points(path) -> np.ndarray:
    """PLANE.csv rows (u_px, v_px, x_mm, y_mm, z_mm), at least four."""
    lines = data_lines(read_text(path))
    if not lines:
        raise InputError(path, None, "is empty; needs the header u_px,v_px,x_mm,y_mm,z_mm and >= 4 rows")
    n0, header = lines[0]
    cols = tuple(c.strip() for c in header.split(","))
    if cols != PLANE_COLUMNS:
        raise InputError(path, f"line {n0}", f"header must be {','.join(PLANE_COLUMNS)}, got {header.strip()!r}")
    rows = []
    for n, line in lines[1:]:
        parts = line.split(",")
        if len(parts) != 5:
            raise InputError(path, f"line {n}", f"needs 5 values, got {len(parts)}")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise InputError(path, f"line {n}", "values must be numbers") from None
        if not all(np.isfinite(vals)):
            raise InputError(path, f"line {n}", "values must be finite")
        rows.append(vals)
    if len(rows) < 4:
        raise InputError(path, None, f"needs at least 4 points, got {len(rows)}")
    return np.array(rows)


def find_corners(img, cols: int, rows: int):
    """Sub-pixel inner corners (cols*rows, 2) of a checkerboard, or None."""
    import cv2

    grey = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    # found on a copy at most 1024 px wide (fast), refined at full resolution
    f = max(1, int(np.ceil(grey.shape[1] / 1024)))
    small = cv2.resize(grey, (grey.shape[1] // f, grey.shape[0] // f), interpolation=cv2.INTER_AREA)
    ok, corners = cv2.findChessboardCornersSB(small, (cols, rows))
    if not ok:
        return None
    corners = ((corners.reshape(-1, 2) + 0.5) * f - 0.5).astype(np.float32)
    spacing = np.median(np.linalg.norm(np.diff(corners.reshape(rows, cols, 2), axis=1), axis=2))
    win = int(np.clip(spacing / 4, 3, 25))
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-4)
    return cv2.cornerSubPix(grey, corners.reshape(-1, 1, 2), (win, win), (-1, -1), crit).reshape(-1, 2)


def calibrate(images, names, cols: int, rows: int, square_mm: float, plane_points: np.ndarray,
              insertion_px, plane: str = "xz", plane_file: str = "PLANE.csv") -> CameraModel:
    """A CameraModel from pattern images and marked plane points (docs/camera.md)."""
    import cv2

    if plane not in PLANES:
        raise InputError("command line", "--plane", f"must be one of {', '.join(PLANES)}")
    obj = np.zeros((cols * rows, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_mm
    size = None
    found, used = [], []
    for img, name in zip(images, names):
        s = (img.shape[1], img.shape[0])
        if size is None:
            size = s
        elif s != size:
            raise InputError(name, None, f"is {s[0]}x{s[1]} px, the first pattern image is {size[0]}x{size[1]}")
        corners = find_corners(img, cols, rows)
        if corners is not None:
            found.append(corners)
            used.append(name)
    if len(found) < 3:
        raise InputError("command line", "IMAGES",
                         f"the {cols}x{rows} checkerboard was found in {len(found)} of {len(images)} images; "
                         "calibration needs at least 3 (tilted views, inner corners counted)")
    flags = cv2.CALIB_FIX_K3
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera([obj] * len(found), found, size, None, None, flags=flags)
    dist = np.asarray(dist, float).reshape(-1)[:5]
    # the plane: marked points, undistorted, to the plane's two coordinates
    uv, xyz = plane_points[:, :2], plane_points[:, 2:]
    a, b = (AXIS_INDEX[c] for c in plane)
    c = 3 - a - b
    off = xyz[:, c]
    if np.ptp(off) > 0.05:
        raise InputError(plane_file, f"{'xyz'[c]}_mm",
                         f"the points must lie on the plane {plane} (one {'xyz'[c]}), got a spread of {np.ptp(off):.3f} mm")
    model = CameraModel((int(size[0]), int(size[1])), K, dist, np.eye(3), plane, float(np.mean(off)),
                        (float(insertion_px[0]), float(insertion_px[1])))
    ideal = model.undistort_px(uv)
    ab = xyz[:, [a, b]]
    if np.linalg.matrix_rank(np.column_stack([ab, np.ones(len(ab))]), tol=1e-6) < 3:
        raise InputError(plane_file, None, "the points are collinear; the plane needs four not on one line")
    H, _ = cv2.findHomography(ab.astype(np.float64), ideal.astype(np.float64), 0)
    if H is None:
        raise InputError(plane_file, None, "no homography fits these points")
    model = CameraModel(model.image_size_px, K, dist, H / H[2, 2], plane, model.plane_offset_mm,
                        model.insertion_point_px)
    resid_mm = np.linalg.norm(model.px_to_plane(uv) - ab, axis=1)
    origin = model.px_to_base(np.array([insertion_px], float))[0]
    miss = float(np.linalg.norm(model.base_to_plane(origin[None])[0]))
    if miss > 1.0:
        raise InputError("command line", "--insertion-point-px",
                         f"maps to {np.round(origin, 2).tolist()} mm in the base frame of {plane_file}; the insertion "
                         f"point is the origin (off by {miss:.2f} mm, more than 1 mm)")
    info = {"pattern": f"checkerboard {cols}x{rows}", "square_mm": float(square_mm),
            "images_used": len(found), "images_given": len(images),
            "reprojection_rms_px": float(rms), "plane_points": len(plane_points),
            "plane_residual_max_mm": float(resid_mm.max()), "plane_residual_rms_mm": float(np.sqrt(np.mean(resid_mm**2))),
            "insertion_point_offset_mm": miss, "mm_per_px": 0.0}
    model = CameraModel(model.image_size_px, K, dist, model.homography, plane, model.plane_offset_mm,
                        model.insertion_point_px, info=info)
    info["mm_per_px"] = model.mm_per_px()
    return model
