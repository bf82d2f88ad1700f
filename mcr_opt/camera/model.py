"""The calibrated top-view camera (``CAMERA.toml``, docs/file-formats.md): pixels <-> base frame.

A camera is a pinhole with lens distortion (OpenCV's model: ``camera_matrix`` K and
``distortion`` [k1, k2, p1, p2, k3]) looking at the phantom's plane. The plane is spanned
by two base-frame axes (``plane = "xz"`` for the shipped planar ducts) at a fixed value of
the third (``plane_offset_mm``); ``homography`` H maps plane coordinates in mm, in the
order the plane names them (x then z for "xz"), to *undistorted* pixels (the image the
pinhole K alone would make). A pixel of a frame maps to the base frame by undistorting it
with K and the distortion, then H^-1. The insertion point (the base frame's origin) is
also given in pixels: the tracker looks for the robot there.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..fileio import Section, atomic_write_text, read_toml, toml_value

FORMAT = "mcr-opt/camera"
VERSION = 1
PLANES = ("xz", "xy", "yz")
AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class TrackingSettings:
    """How the tracker reads a frame ([tracking] of CAMERA.toml; all optional)."""

    robot_diameter_mm: float = 2.0  # the body's width in the image
    dark_ratio: float = 0.5  # robot pixels are darker than this fraction of the local background
    max_gap_mm: float = 1.2  # the longest stretch of the body that may be hidden (glare, a bubble)
    max_fit_rms_mm: float = 0.08  # refused when the centerline's points scatter more about the fit
    width_tolerance: float = 0.3  # measured body width within +-30 % of the diameter


@dataclass(frozen=True)
class CameraModel:
    image_size_px: tuple[int, int]  # (width, height)
    camera_matrix: np.ndarray  # (3, 3)
    distortion: np.ndarray  # (5,) k1 k2 p1 p2 k3
    homography: np.ndarray  # (3, 3) plane mm -> undistorted px
    plane: str = "xz"
    plane_offset_mm: float = 0.0
    insertion_point_px: tuple[float, float] = (0.0, 0.0)
    tracking: TrackingSettings = field(default_factory=TrackingSettings)
    info: dict = field(default_factory=dict)  # calibration quality, written as [calibration]

    # -- plane <-> base frame
    @property
    def axes(self) -> tuple[int, int, int]:
        """Indices of the plane's two axes and of its normal axis."""
        a, b = (AXIS_INDEX[c] for c in self.plane)
        return a, b, 3 - a - b

    def plane_to_base(self, ab_mm) -> np.ndarray:
        ab = np.asarray(ab_mm, dtype=float).reshape(-1, 2)
        a, b, c = self.axes
        out = np.empty((len(ab), 3))
        out[:, a], out[:, b], out[:, c] = ab[:, 0], ab[:, 1], self.plane_offset_mm
        return out

    def base_to_plane(self, xyz_mm) -> np.ndarray:
        p = np.asarray(xyz_mm, dtype=float).reshape(-1, 3)
        a, b, _ = self.axes
        return p[:, [a, b]]

    # -- pixels <-> plane
    def undistort_px(self, uv) -> np.ndarray:
        """Frame pixels -> undistorted pixels (K alone)."""
        import cv2

        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        if not len(uv):
            return np.zeros((0, 2))
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-9)
        out = cv2.undistortPoints(uv, self.camera_matrix, self.distortion, None, None, self.camera_matrix, crit)
        return out.reshape(-1, 2)

    def distort_px(self, uv_ideal) -> np.ndarray:
        """Undistorted pixels -> frame pixels (OpenCV's forward distortion model)."""
        uv = np.asarray(uv_ideal, dtype=float).reshape(-1, 2)
        K, d = self.camera_matrix, self.distortion
        x = (uv[:, 0] - K[0, 2]) / K[0, 0]
        y = (uv[:, 1] - K[1, 2]) / K[1, 1]
        r2 = x * x + y * y
        radial = 1 + d[0] * r2 + d[1] * r2**2 + d[4] * r2**3
        xd = x * radial + 2 * d[2] * x * y + d[3] * (r2 + 2 * x * x)
        yd = y * radial + d[2] * (r2 + 2 * y * y) + 2 * d[3] * x * y
        return np.column_stack([K[0, 0] * xd + K[0, 2], K[1, 1] * yd + K[1, 2]])

    def px_to_plane(self, uv) -> np.ndarray:
        ideal = self.undistort_px(uv)
        return _apply_h(np.linalg.inv(self.homography), ideal)

    def plane_to_px(self, ab_mm) -> np.ndarray:
        return self.distort_px(_apply_h(self.homography, np.asarray(ab_mm, float).reshape(-1, 2)))

    def px_to_base(self, uv) -> np.ndarray:
        return self.plane_to_base(self.px_to_plane(uv))

    def base_to_px(self, xyz_mm) -> np.ndarray:
        """Base-frame points projected along the plane's normal onto the plane, to pixels."""
        return self.plane_to_px(self.base_to_plane(xyz_mm))

    def mm_per_px(self) -> float:
        """Scale near the insertion point [mm per pixel]."""
        p0 = np.asarray(self.insertion_point_px, float)
        ab = self.px_to_plane(np.array([p0, p0 + [1.0, 0.0], p0 + [0.0, 1.0]]))
        return float(np.mean(np.linalg.norm(ab[1:] - ab[0], axis=1)))

    # -- file
    def to_toml(self) -> str:
        t = self.tracking
        lines = [f'format = "{FORMAT}"', f"version = {VERSION}",
                 f"image_size_px = {toml_value(list(self.image_size_px))}",
                 f"camera_matrix = {toml_value(self.camera_matrix)}",
                 "# OpenCV order: k1, k2, p1, p2, k3",
                 f"distortion = {toml_value(self.distortion)}",
                 "# plane coordinates in mm (the plane's two axes, in its order) -> undistorted pixels",
                 f"homography = {toml_value(self.homography / self.homography[2, 2])}",
                 f"plane = {toml_value(self.plane)}",
                 f"plane_offset_mm = {toml_value(self.plane_offset_mm)}",
                 f"insertion_point_px = {toml_value(list(self.insertion_point_px))}",
                 "", "[tracking]",
                 f"robot_diameter_mm = {toml_value(t.robot_diameter_mm)}",
                 f"dark_ratio = {toml_value(t.dark_ratio)}",
                 f"max_gap_mm = {toml_value(t.max_gap_mm)}",
                 f"max_fit_rms_mm = {toml_value(t.max_fit_rms_mm)}",
                 f"width_tolerance = {toml_value(t.width_tolerance)}"]
        if self.info:
            lines += ["", "[calibration]"] + [f"{k} = {toml_value(v)}" for k, v in self.info.items()]
        return "\n".join(lines) + "\n"

    def write(self, path) -> None:
        atomic_write_text(path, self.to_toml())


def _apply_h(H, ab) -> np.ndarray:
    ab = np.asarray(ab, dtype=float).reshape(-1, 2)
    h = np.column_stack([ab, np.ones(len(ab))]) @ np.asarray(H, float).T
    return h[:, :2] / h[:, 2:3]


def read_camera(path) -> CameraModel:
    """Read and check a CAMERA.toml; every error names the file and key."""
    path = Path(path)
    top = Section(path, read_toml(path))
    if top.raw("format", None) != FORMAT:
        raise top.error("format", f"must be {FORMAT!r}, got {top.raw('format', None)!r}")
    version = top.number("version", required=True, integer=True)
    if version != VERSION:
        raise top.error("version", f"must be {VERSION}, got {version}")
    size = top.array("image_size_px", (2,), required=True, min=16, max=100000)
    if not np.all(size == np.round(size)):
        raise top.error("image_size_px", "must be two whole numbers (width, height)")
    K = top.array("camera_matrix", (3, 3), required=True)
    if not (K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1]) and K[1, 0] == 0 and K[0, 1] == 0):
        raise top.error("camera_matrix", "must be [[fx,0,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0")
    dist = top.array("distortion", (5,), required=True, min=-100, max=100)
    H = top.array("homography", (3, 3), required=True)
    if abs(np.linalg.det(H)) < 1e-12 * max(1.0, np.abs(H).max()) ** 3:
        raise top.error("homography", "is singular")
    plane = top.string("plane", "xz", choices=PLANES)
    offset = top.number("plane_offset_mm", 0.0)
    ins = top.array("insertion_point_px", (2,), required=True)
    if not (0 <= ins[0] < size[0] and 0 <= ins[1] < size[1]):
        raise top.error("insertion_point_px", f"must lie inside the {int(size[0])}x{int(size[1])} image")
    tr = top.sub("tracking")
    tracking = TrackingSettings(
        robot_diameter_mm=tr.number("robot_diameter_mm", 2.0, min=0.1, max=20),
        dark_ratio=tr.number("dark_ratio", 0.5, min=0.05, max=0.95),
        max_gap_mm=tr.number("max_gap_mm", 1.2, min=0, max=10),
        max_fit_rms_mm=tr.number("max_fit_rms_mm", 0.08, min=0, min_exclusive=True, max=5),
        width_tolerance=tr.number("width_tolerance", 0.3, min=0.05, max=0.9))
    tr.finish()
    info = {}
    if top.has("calibration"):
        cal = top.raw("calibration")
        if not isinstance(cal, dict):
            raise top.error("calibration", "must be a table")
        info = dict(cal)
    top.finish()
    return CameraModel((int(size[0]), int(size[1])), K, dist, H / H[2, 2], plane, offset,
                       (float(ins[0]), float(ins[1])), tracking, info)

