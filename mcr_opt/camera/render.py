"""A synthetic top-view camera: frames of the robot in its phantom, and calibration patterns.

The renderer knows the scene, not the tracker: a camera *pose* (rotation and translation
of a pinhole over the phantom), intrinsics and lens distortion; every drawn object is a 3-D
outline in the base frame, projected with OpenCV's ``projectPoints`` (pinhole plus
distortion) and filled with sub-pixel anti-aliasing. The robot is a 2 mm-wide body around
the known centerline, its rounded tip included; behind the insertion point it is inside an
opaque sleeve. Then the degradations, all seeded: the dyed lubricant in the channel and its
two darker edges, uneven light (a gradient and vignetting), glare, small occluding bubbles,
optical blur, sensor noise, 8-bit quantization. The tracker is tested on these frames
against the centerline that was drawn (docs/camera.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .model import CameraModel

# Per-channel reflectances (B, G, R), relative to a white reference.
PHANTOM = (0.86, 0.85, 0.88)
LUBRICANT = (0.80, 0.62, 0.45)  # blue-dyed
CHANNEL_EDGE = (0.62, 0.58, 0.58)
SLEEVE = (0.66, 0.66, 0.62)
ROBOT = (0.13, 0.12, 0.13)  # NdFeB-doped silicone: dark
ROBOT_SHEEN = (0.24, 0.23, 0.24)  # the glossy top of the body, a narrow stripe along it


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return {"x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


@dataclass(frozen=True)
class Scene:
    """The camera over the phantom (base frame, mm); the plane is base y = 0.

    Default: a 2048 x 1536 sensor with 3.45 um pixels behind a 35 mm lens (f = 10145 px)
    at 318 mm, about 0.031 mm per pixel, looking down the base -y axis with a tilt of a
    few degrees, barrel distortion of about 8 px at the corners. The image's u axis runs
    along base +x, v along base +z; the insertion point sits near the top edge.
    """

    image_size_px: tuple[int, int] = (2048, 1536)
    focal_px: float = 10145.0
    principal_px: tuple[float, float] = (1031.0, 771.0)
    distortion: tuple[float, ...] = (-0.45, 0.9, 3e-4, -2e-4, 0.0)
    distance_mm: float = 318.0
    tilt_deg: tuple[float, float, float] = (2.0, -1.5, 0.8)  # about camera x, y, z
    look_at_mm: tuple[float, float] = (-6.0, 17.0)  # plane point (x, z) below the camera

    @property
    def K(self) -> np.ndarray:
        f = self.focal_px
        return np.array([[f, 0, self.principal_px[0]], [0, f, self.principal_px[1]], [0, 0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        return np.asarray(self.distortion, dtype=float)

    @property
    def R(self) -> np.ndarray:
        """base -> camera rotation: camera z down base -y, camera x along base +x."""
        R0 = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # rows: cam x, y, z in base
        tx, ty, tz = np.radians(self.tilt_deg)
        return _rot("z", tz) @ _rot("y", ty) @ _rot("x", tx) @ R0

    @property
    def t(self) -> np.ndarray:
        """Translation so that the optical axis meets the plane at ``look_at_mm``."""
        target = np.array([self.look_at_mm[0], 0.0, self.look_at_mm[1]])
        centre = target - self.R[2] * self.distance_mm  # camera centre, base frame
        return -self.R @ centre

    def project(self, xyz_mm) -> np.ndarray:
        """Base-frame points -> frame pixels (pinhole, then distortion)."""
        import cv2

        pts = np.ascontiguousarray(np.asarray(xyz_mm, dtype=np.float64).reshape(-1, 3))
        rvec, _ = cv2.Rodrigues(self.R)
        uv, _ = cv2.projectPoints(pts, rvec, self.t, self.K, self.dist)
        return uv.reshape(-1, 2)

    def homography(self) -> np.ndarray:
        """Plane (x, z) mm -> undistorted pixels: K [r_x r_z t]."""
        H = self.K @ np.column_stack([self.R[:, 0], self.R[:, 2], self.t])
        return H / H[2, 2]

    def camera_model(self) -> CameraModel:
        """The exact CameraModel of this scene (what a perfect calibration would find)."""
        ins = self.project([[0.0, 0.0, 0.0]])[0]
        return CameraModel(self.image_size_px, self.K, self.dist, self.homography(), "xz", 0.0,
                           (float(ins[0]), float(ins[1])))

    def board_pose(self, rx_deg: float, ry_deg: float, offset_mm=(0.0, 0.0, 0.0)):
        """(R, t) of a calibration board tilted about its own x and y, its origin near the
        middle of the view (board frame: x, y in its plane, z its normal)."""
        # the board lying on the phantom: board x = base x, board y = base z, normal -y
        Rb = np.column_stack([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
        Rb = Rb @ _rot("x", np.radians(rx_deg)) @ _rot("y", np.radians(ry_deg))
        origin = np.array([self.look_at_mm[0], 0.0, self.look_at_mm[1]]) + np.asarray(offset_mm, float)
        return Rb, origin


@dataclass(frozen=True)
class Degradations:
    """Everything that makes a real frame harder than a drawing (all seeded)."""

    blur_px: float = 1.2  # Gaussian sigma of the optics' blur, pixels
    noise: float = 3.0  # sensor noise sigma, 8-bit levels
    exposure: float = 235.0  # 8-bit level of a white reference at full light
    light_min: float = 0.6  # the darkest corner's light, fraction of the brightest
    glare_spots: int = 4  # bright reflections scattered over the phantom
    glare_on_robot: int = 1  # reflections on the robot's body (small, not across it)
    bubbles: int = 1  # small bright bubbles partly over the body (< max gap across)
    bubble_mm: float = 0.7  # their diameter
    channel: bool = True  # draw the lubricant-filled channel and its edges
    channel_width_mm: float = 3.0
    occlusions: tuple = ()  # (arc_mm, length_mm): the body hidden across its whole width
    tip_glare: bool = False  # a saturated reflection over the tip

    @staticmethod
    def random(rng) -> "Degradations":
        """A random but readable frame: the ranges of the accuracy test (docs/camera.md)."""
        return Degradations(blur_px=float(rng.uniform(0.6, 2.0)), noise=float(rng.uniform(1.5, 5.0)),
                            exposure=float(rng.uniform(190, 245)), light_min=float(rng.uniform(0.45, 0.9)),
                            glare_spots=int(rng.integers(0, 7)), glare_on_robot=int(rng.integers(0, 3)),
                            bubbles=int(rng.integers(0, 3)), bubble_mm=float(rng.uniform(0.4, 0.9)))


@dataclass
class Renderer:
    scene: Scene = field(default_factory=Scene)

    # ------------------------------------------------------------- geometry helpers
    def _fill(self, mask, outline_xyz, value: int = 255) -> None:
        import cv2

        uv = self.scene.project(outline_xyz)
        pts = np.round(uv * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.fillPoly(mask, [pts], value, lineType=cv2.LINE_AA, shift=4)

    @staticmethod
    def _band(centre_xyz, half_width: float, *, cap_end: bool = False):
        """Outline of a band of ``half_width`` around a polyline in the plane's normal
        direction (y): left side, optional round cap at the end, right side back."""
        c = _densify(np.asarray(centre_xyz, dtype=float), 0.1)
        T = np.gradient(c, axis=0)
        T /= np.linalg.norm(T, axis=1, keepdims=True)
        N = np.cross(T, [0.0, 1.0, 0.0])
        N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
        left, right = c + half_width * N, c - half_width * N
        parts = [left]
        if cap_end:
            th = np.linspace(0, np.pi, 33)[1:-1]
            parts.append(c[-1] + half_width * (np.cos(th)[:, None] * N[-1] + np.sin(th)[:, None] * T[-1]))
        parts.append(right[::-1])
        return np.vstack(parts)

    @staticmethod
    def _disc(centre_xyz, radius: float):
        th = np.linspace(0, 2 * np.pi, 49)[:-1]
        c = np.asarray(centre_xyz, float)
        return c + radius * np.column_stack([np.cos(th), np.zeros_like(th), np.sin(th)])

    def _mask(self):
        w, h = self.scene.image_size_px
        return np.zeros((h, w), np.uint8)

    # ------------------------------------------------------------- frames
    def frame(self, centerline_mm, *, path_mm=None, degradations: Degradations | None = None,
              seed: int = 0, robot_diameter_mm: float = 2.0, colour: bool = True) -> np.ndarray:
        """A BGR uint8 frame of the robot whose centerline (base frame, mm, from the
        insertion point to the tip) is ``centerline_mm``; the channel follows ``path_mm``
        (default: the centerline itself). ``colour=False``: a grey frame (a mono camera;
        three times faster to make)."""
        import cv2

        d = degradations or Degradations()
        rng = np.random.default_rng(seed)
        w, h = self.scene.image_size_px
        r = robot_diameter_mm / 2
        centre = np.asarray(centerline_mm, dtype=float).reshape(-1, 3)
        layers = []  # (coverage mask uint8, BGR reflectance)
        lumen = _extend_back(np.asarray(path_mm if path_mm is not None else centre, float).reshape(-1, 3), 40.0)
        if d.channel and len(lumen) >= 2:
            m = self._mask()
            self._fill(m, self._band(lumen, d.channel_width_mm / 2))
            layers.append((m, LUBRICANT))
            for side in (+1, -1):
                edge = self._mask()
                band = self._band(lumen, d.channel_width_mm / 2 + 0.06)
                n = len(band) // 2
                outer = band[:n] if side > 0 else band[n:][::-1]
                inner = self._band(lumen, d.channel_width_mm / 2 - 0.06)
                inner = inner[:n] if side > 0 else inner[n:][::-1]
                self._fill(edge, np.vstack([outer, inner[::-1]]))
                layers.append((edge, CHANNEL_EDGE))
        body = np.vstack([[[0.0, 0.0, -2.0]], centre]) if len(centre) else centre
        if len(centre) >= 2:
            # the rounded tip's apex is the centerline's end: the band stops a radius short
            arc_b = _arcs(body)
            keep = arc_b < arc_b[-1] - r
            body = np.vstack([body[keep], _at_arc(body, arc_b, arc_b[-1] - r)])
            m = self._mask()
            self._fill(m, self._band(body, r, cap_end=True))
            layers.append((m, ROBOT))
            sheen = self._mask()
            self._fill(sheen, self._band(body[:-1] if len(body) > 3 else body, 0.12))
            layers.append((sheen, ROBOT_SHEEN))
        sleeve = self._mask()
        self._fill(sleeve, self._band(np.array([[0, 0, -60.0], [0, 0, 0.0]]), r + 0.5))
        layers.append((sleeve, SLEEVE))
        arc = _arcs(centre)
        for k in range(d.bubbles if len(centre) >= 2 else 0):
            s = rng.uniform(2.0, arc[-1] - 1.0) if arc[-1] > 3 else 0.0
            p = _at_arc(centre, arc, s) + np.array([rng.uniform(-0.5, 0.5) * r, 0, 0])
            m = self._mask()
            self._fill(m, self._disc(p, d.bubble_mm / 2))
            layers.append((m, PHANTOM))
        for s, length in d.occlusions:
            a, b = _at_arc(centre, arc, s), _at_arc(centre, arc, s + length)
            m = self._mask()
            self._fill(m, self._band(np.array([a, b]), r + 0.6))
            layers.append((m, PHANTOM))

        def tone(bgr):  # a reflectance as this camera sees it
            bgr = np.asarray(bgr, np.float32)
            return bgr if colour else np.array([bgr @ np.array([0.114, 0.587, 0.299], np.float32)])

        img = np.empty((h, w, 3 if colour else 1), np.float32)
        img[:] = tone(PHANTOM)
        for m, reflectance in layers:
            x, y, bw, bh = cv2.boundingRect(m)  # only where the layer covers anything
            if bw == 0 or bh == 0:
                continue
            sub = img[y:y + bh, x:x + bw]
            a = m[y:y + bh, x:x + bw].astype(np.float32) * (1 / 255)
            sub += a[:, :, None] * (tone(reflectance) - sub)
        # light: gradient + vignetting on a coarse grid, smooth when enlarged
        gy, gx = np.mgrid[0:1:12j, 0:1:16j]
        ang = rng.uniform(0, 2 * np.pi)
        grad = (np.cos(ang) * (gx - 0.5) + np.sin(ang) * (gy - 0.5)) + 0.5
        vig = ((gx - rng.uniform(0.3, 0.7)) ** 2 + (gy - rng.uniform(0.3, 0.7)) ** 2)
        light = 1.0 - 0.6 * grad - 0.4 * vig / vig.max()
        light = d.light_min + (1 - d.light_min) * (light - light.min()) / (np.ptp(light) + 1e-12)
        light = cv2.resize(light.astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
        img *= light[:, :, None]
        glare = np.zeros((h, w), np.float32)
        spots = [self.scene.project([[rng.uniform(-35, 25), 0, rng.uniform(-2, 45)]])[0]
                 for _ in range(d.glare_spots)]
        for k in range(d.glare_on_robot if len(centre) >= 2 else 0):
            s = rng.uniform(1.5, max(arc[-1] - 1.5, 1.6))
            p = _at_arc(centre, arc, s) + np.array([rng.uniform(-0.6, 0.6) * r, 0, 0])
            spots.append(self.scene.project([p])[0])
        for k, (u, v) in enumerate(spots):
            small = k >= d.glare_spots  # reflections on the body are small
            size = rng.uniform(4, 9) if small else rng.uniform(8, 40)
            cv2.ellipse(glare, (int(u), int(v)), (int(size), int(size * rng.uniform(0.4, 1.0))),
                        float(rng.uniform(0, 180)), 0, 360, float(rng.uniform(0.6, 1.2)), -1, cv2.LINE_AA)
        if d.tip_glare and len(centre) >= 2:
            u, v = self.scene.project([centre[-1]])[0]
            rad = int(1.6 * r / self.scene.camera_model().mm_per_px())
            cv2.circle(glare, (int(u), int(v)), rad, 1.5, -1, cv2.LINE_AA)
        if d.glare_spots or d.glare_on_robot or d.tip_glare:
            glare = cv2.GaussianBlur(glare, (0, 0), 3.0)
            img += glare[:, :, None]
        img *= d.exposure
        if d.blur_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), d.blur_px).reshape(img.shape)
        if d.noise > 0:
            img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(d.noise)
        out = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        return out if colour else out[:, :, 0]

    # ------------------------------------------------------------- calibration
    def checkerboard(self, cols: int, rows: int, square_mm: float, rx_deg: float, ry_deg: float,
                     offset_mm=(0.0, 0.0, 0.0), *, seed: int = 0, blur_px: float = 1.0,
                     noise: float = 2.0) -> np.ndarray:
        """A frame of a checkerboard with ``cols x rows`` inner corners, squares of
        ``square_mm``, tilted by (rx, ry) about its own axes, on a white margin."""
        import cv2

        rng = np.random.default_rng(seed)
        Rb, origin = self.scene.board_pose(rx_deg, ry_deg, offset_mm)
        w, h = self.scene.image_size_px
        nx, ny = cols + 1, rows + 1  # squares
        x0, y0 = -nx * square_mm / 2, -ny * square_mm / 2

        def to_base(xy):
            xy = np.asarray(xy, float)
            return origin + np.column_stack([xy[:, 0], xy[:, 1], np.zeros(len(xy))]) @ Rb.T

        def square(i, j, margin=0.0):
            a = np.array([x0 + i * square_mm - margin, y0 + j * square_mm - margin])
            b = a + square_mm + 2 * margin
            t = np.linspace(0, 1, 9)[:-1]
            edges = [np.column_stack([a[0] + (b[0] - a[0]) * t, np.full_like(t, a[1])]),
                     np.column_stack([np.full_like(t, b[0]), a[1] + (b[1] - a[1]) * t]),
                     np.column_stack([b[0] - (b[0] - a[0]) * t, np.full_like(t, b[1])]),
                     np.column_stack([np.full_like(t, a[0]), b[1] - (b[1] - a[1]) * t])]
            return to_base(np.vstack(edges))

        board = np.zeros((h, w), np.uint8)
        # white board with a margin of one square around the pattern
        margin = self._mask()
        a = np.array([x0 - square_mm, y0 - square_mm])
        b = np.array([x0 + (nx + 1) * square_mm, y0 + (ny + 1) * square_mm])
        t = np.linspace(0, 1, 33)[:-1]
        outline = np.vstack([np.column_stack([a[0] + (b[0] - a[0]) * t, np.full_like(t, a[1])]),
                             np.column_stack([np.full_like(t, b[0]), a[1] + (b[1] - a[1]) * t]),
                             np.column_stack([b[0] - (b[0] - a[0]) * t, np.full_like(t, b[1])]),
                             np.column_stack([np.full_like(t, a[0]), b[1] - (b[1] - a[1]) * t])])
        self._fill(margin, to_base(outline))
        for i in range(nx):
            for j in range(ny):
                if (i + j) % 2 == 0:
                    self._fill(board, square(i, j))
        m = margin.astype(np.float32) / 255
        k = board.astype(np.float32) / 255
        img = 0.35 + m * (0.92 - 0.35)  # grey table, white board
        img = img + k * (0.08 - img)  # black squares
        img *= 230.0
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(noise)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    def plane_points(self, xz_mm) -> np.ndarray:
        """Rows ``u_px, v_px, x_mm, y_mm, z_mm`` of marked points on the plane (as a lab
        would click them in a frame: here projected exactly)."""
        xz = np.asarray(xz_mm, dtype=float).reshape(-1, 2)
        xyz = np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]])
        return np.column_stack([self.scene.project(xyz), xyz])


def _arcs(points) -> np.ndarray:
    p = np.asarray(points, float)
    if len(p) < 2:
        return np.zeros(max(len(p), 1))
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def _at_arc(points, arc, s) -> np.ndarray:
    s = float(np.clip(s, 0, arc[-1]))
    return np.array([np.interp(s, arc, np.asarray(points)[:, k]) for k in range(3)])


def _densify(points, step: float) -> np.ndarray:
    p = np.asarray(points, float)
    if len(p) < 2:
        return p
    arc = _arcs(p)
    n = max(int(np.ceil(arc[-1] / step)), 1) + 1
    s = np.linspace(0, arc[-1], n)
    return np.column_stack([np.interp(s, arc, p[:, k]) for k in range(3)])


def _extend_back(points, length: float) -> np.ndarray:
    """The path with a straight piece before its first point, along -(first tangent)."""
    p = np.asarray(points, float)
    if len(p) < 2:
        return p
    t = p[1] - p[0]
    t = t / (np.linalg.norm(t) + 1e-12)
    return np.vstack([[p[0] - length * t], p])


def planar_centerline(curvature_per_mm, length_mm: float, step_mm: float = 0.1) -> np.ndarray:
    """A centerline in the base x-z plane from the insertion point, leaving along +z, with
    curvature ``curvature_per_mm(s)`` [1/mm] at arc ``s`` (positive bends towards +x)."""
    s = np.arange(0.0, length_mm + 1e-9, step_mm)
    if s[-1] < length_mm - 1e-9:
        s = np.append(s, length_mm)
    kappa = np.asarray(curvature_per_mm(s), float) * np.ones_like(s)
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * np.diff(s))])
    ds = np.diff(s)
    mid = 0.5 * (heading[1:] + heading[:-1])
    x = np.concatenate([[0.0], np.cumsum(np.sin(mid) * ds)])
    z = np.concatenate([[0.0], np.cumsum(np.cos(mid) * ds)])
    return np.column_stack([x, np.zeros_like(x), z])


def random_centerline(rng, scene: Scene, length_range=(8.0, 50.0), margin_mm: float = 3.0) -> np.ndarray:
    """A random smooth planar shape (a sum of three curvature waves, up to about 0.1/mm)
    whose body stays inside the view by ``margin_mm``."""
    w, h = scene.image_size_px
    mm_px = scene.camera_model().mm_per_px()
    for _ in range(200):
        length = rng.uniform(*length_range)
        a = rng.uniform(-0.06, 0.06, 3)
        f = rng.uniform(0.02, 0.15, 3)
        ph = rng.uniform(0, 2 * np.pi, 3)
        pts = planar_centerline(lambda s: sum(a[i] * np.cos(f[i] * s + ph[i]) for i in range(3)), length)
        uv = scene.project(pts)
        m = margin_mm / mm_px
        if np.all((uv[:, 0] > m) & (uv[:, 0] < w - m) & (uv[:, 1] > m) & (uv[:, 1] < h - m)):
            return pts
    raise RuntimeError("no random shape fits the view")


# Board tilts (about its x and y, degrees) and shifts (mm) of the calibration views: tilted
# views are what separates the focal length from the distance in Zhang's method.
CALIBRATION_VIEWS = ((0, 0, (0, 0, 0)), (25, 0, (0, 0, 0)), (-25, 0, (0, 0, 0)), (0, 25, (0, 0, 0)),
                     (0, -25, (0, 0, 0)), (18, 18, (-10, 0, 6)), (-18, 18, (10, 0, -6)),
                     (18, -18, (8, 0, 8)), (-20, -15, (-8, 0, -8)))
# Marked points on the phantom (base x, z in mm) for the plane's homography.
PLANE_MARKS_XZ = ((-30.0, 0.0), (20.0, 0.0), (-30.0, 40.0), (20.0, 40.0), (0.0, 20.0), (-10.0, 10.0))


def calibration_set(renderer: Renderer, cols: int = 9, rows: int = 6, square_mm: float = 4.0):
    """What a lab would collect to calibrate: checkerboard frames, the marked plane points
    (u, v, x, y, z rows) and the insertion point in pixels."""
    images = [renderer.checkerboard(cols, rows, square_mm, rx, ry, off, seed=k)
              for k, (rx, ry, off) in enumerate(CALIBRATION_VIEWS)]
    plane = renderer.plane_points(PLANE_MARKS_XZ)
    ins = renderer.scene.project([[0.0, 0.0, 0.0]])[0]
    return images, plane, (float(ins[0]), float(ins[1]))


def to_base_mm(points_m, base_origin_m, base_rotation) -> np.ndarray:
    """World points [m] -> base frame [mm]: R0^T (p - o)."""
    R0 = np.asarray(base_rotation, dtype=float)
    return (np.asarray(points_m, dtype=float) - np.asarray(base_origin_m, dtype=float)) @ R0 * 1e3


def replay_centerline_mm(frame, design) -> np.ndarray:
    """A replay Frame's centerline in the base frame, mm (from the insertion point)."""
    return to_base_mm(frame.points_m, design.base_origin_m, design.base_rotation)
