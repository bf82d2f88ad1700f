"""The robot's centerline from one top-view frame (docs/camera.md, "Tracking").

1. **Segment** on a 4x smaller copy: divide by the local background (a grey-level
   dilation wider than the body, which removes the dark robot and keeps the light
   falloff), keep what is darker than ``dark_ratio`` of it, close gaps shorter than
   ``max_gap_mm`` (glare on the body, a bubble), keep the component at the insertion point.
2. **Skeletonize** it (scikit-image), take the skeleton's longest route from the
   insertion point (a shortest-path tree on the skeleton's pixels): the order from the base.
3. **Refine** at full resolution: across the body every 0.3 mm, a grey-level profile; each
   edge where it crosses half-way between the body's level and that side's surroundings; the
   centre is the middle of the two edges (sub-pixel, and blind to a reflection in the middle
   of the body). Profiles whose width is off the median are dropped; the tip is where the
   profile along the body crosses the same level.
4. **Map** the centres through the calibration (undistortion, plane homography), fit a
   smoothing spline from the insertion point to the tip and resample it every 1 mm of arc
   (the points of the ``points-v1`` tracker, docs/file-formats.md).

A frame it cannot read is refused with the reason (:class:`TrackResult.reason`): too dark,
overexposed, a dark object apart from the robot, a branching shape, the body hidden for
longer than ``max_gap_mm``, a body width far from the robot's, the tip outside the image or
under a reflection, centres that scatter about the fit. It never returns a shape it did not
see whole.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import CameraModel

SCALE = 4  # segmentation on a 4x smaller copy (0.125 mm per pixel at the paper's 0.03)
PROFILE_STEP_MM = 0.3  # spacing of the cross-body profiles along the body
SAMPLE_PX = 0.5  # spacing of samples along a profile, full-resolution pixels
SHORT_MM = 3.1  # a body reaching less far from the insertion point is read as one arc from the clamp
# A frame whose sharpest edges (99.9th percentile of the grey level's gradient over the
# local background) change by less than this per mm is out of focus or smeared: refused.
# Sharp frames reach 0.9-2/mm (the sleeve and the channel alone), the robot's edges more.
MIN_SHARPNESS_PER_MM = 0.3


@dataclass
class TrackResult:
    points_mm: np.ndarray | None  # (n, 3) base frame, every 1 mm of arc (n = floor(length)), or None
    reason: str | None = None  # why the frame was refused (points_mm is None)
    length_mm: float = 0.0  # arc length from the insertion point to the tip
    curve_mm: np.ndarray | None = None  # the fitted centerline, dense (base frame)
    width_mm: float = float("nan")  # median body width
    fit_rms_mm: float = float("nan")

    @property
    def ok(self) -> bool:
        return self.points_mm is not None


def _refuse(reason: str) -> TrackResult:
    return TrackResult(None, reason)


def to_gray(image) -> np.ndarray:
    import cv2

    if image.ndim == 2:
        return image
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


class FrameTracker:
    """Tracks frames of one calibrated camera (precomputes what the camera fixes)."""

    def __init__(self, camera: CameraModel):
        self.camera = camera
        self.settings = camera.tracking
        self.mm_px = camera.mm_per_px()
        w, h = camera.image_size_px
        self.small_size = (w // SCALE, h // SCALE)
        self.r_mm = self.settings.robot_diameter_mm / 2
        small_mm = self.mm_px * SCALE
        self.k_bg = 2 * int(np.ceil(2.2 * self.r_mm / small_mm)) + 1  # wider than the body
        self.k_gap = max(3, 2 * int(np.ceil(self.settings.max_gap_mm / small_mm / 2)) + 1)
        self.small_mm = small_mm
        self.ip = np.asarray(camera.insertion_point_px, float)
        self.ip_small = (self.ip + 0.5) / SCALE - 0.5

    def warm_up(self) -> None:
        """Import what tracking needs (scikit-image, SciPy's graphs and splines: about half a
        second on first use), so that a loop's first frame with a robot is not late."""
        import scipy.interpolate  # noqa: F401
        import scipy.ndimage  # noqa: F401
        import scipy.sparse.csgraph  # noqa: F401
        import skimage.morphology  # noqa: F401

        from .. import arcs  # noqa: F401


    # ------------------------------------------------------------------ entry
    def track(self, image) -> TrackResult:
        import cv2

        image = np.asarray(image)
        if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (3, 4)):
            return _refuse(f"not an 8-bit grey or colour image (dtype {image.dtype}, shape {image.shape})")
        w, h = self.camera.image_size_px
        if image.shape[1] != w or image.shape[0] != h:
            return _refuse(f"frame is {image.shape[1]}x{image.shape[0]} px, the camera is {w}x{h}")
        small = to_gray(cv2.resize(image, self.small_size, interpolation=cv2.INTER_AREA))
        bright = float(np.percentile(small[::4, ::4], 90))
        if bright < 40:
            return _refuse(f"too dark (90th percentile {bright:.0f} of 255)")
        saturated = np.count_nonzero(small >= 250) / small.size
        if saturated > 0.25:
            return _refuse(f"overexposed ({100 * saturated:.0f} % of the frame saturated)")
        kb = cv2.getStructuringElement(cv2.MORPH_RECT, (self.k_bg, self.k_bg))
        # a grey-level closing: fills the dark body with its surroundings, and (unlike a
        # plain dilation) does not spread a reflection's brightness over its neighbours
        bg = cv2.blur(cv2.morphologyEx(small, cv2.MORPH_CLOSE, kb), (5, 5)).astype(np.float32)
        np.maximum(bg, 1.0, out=bg)
        ratio = small.astype(np.float32) / bg
        gx = cv2.Sobel(ratio, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(ratio, cv2.CV_32F, 0, 1, ksize=3)
        sharp = float(np.percentile(cv2.magnitude(gx, gy)[::2, ::2], 99.9)) / 8 / self.small_mm
        if sharp < MIN_SHARPNESS_PER_MM:
            return _refuse(f"out of focus or smeared (sharpest edges {sharp:.2f}/mm, "
                           f"needs {MIN_SHARPNESS_PER_MM:g}/mm)")
        mask = (ratio < self.settings.dark_ratio).astype(np.uint8)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
        kg = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (self.k_gap, self.k_gap))
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kg)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        min_area = (self.settings.robot_diameter_mm * 2.0) / self.small_mm**2  # 2 mm of body
        robot = self._robot_label(labels)
        others = [k for k in range(1, n) if k != robot and stats[k, cv2.CC_STAT_AREA] >= min_area]
        if others:
            k = max(others, key=lambda k: stats[k, cv2.CC_STAT_AREA])
            area = stats[k, cv2.CC_STAT_AREA] * self.small_mm**2
            where = "apart from the robot" if robot else "and none at the insertion point"
            return _refuse(f"a dark object of {area:.1f} mm^2 {where} (occlusion or a second object)")
        if robot == 0:
            # nothing dark at the insertion point, nothing dark anywhere: nothing inserted
            return TrackResult(np.zeros((0, 3)), None, 0.0, np.zeros((0, 3)))
        x, y, bw, bh = (int(v) for v in stats[robot, :4])
        pad = 2
        x0, y0 = max(x - pad, 0), max(y - pad, 0)
        x1, y1 = min(x + bw + pad, mask.shape[1]), min(y + bh + pad, mask.shape[0])
        comp = (labels[y0:y1, x0:x1] == robot)
        ys, xs = np.nonzero(comp)
        reach_mm = float(np.max(np.hypot(xs + x0 - self.ip_small[0], ys + y0 - self.ip_small[1]))) * self.small_mm
        if reach_mm < SHORT_MM:
            return self._short(image, bg, (x0, y0, x1, y1), comp)
        route, why = self._route(comp, np.array([x0, y0], float))
        if route is None:
            return _refuse(why)
        return self._refine(image, bg, route)

    # ------------------------------------------------------------------ segmentation
    def _robot_label(self, labels) -> int:
        """The component within the body's radius (plus a margin) of the insertion point."""
        rad = (self.r_mm + 0.7) / self.small_mm
        cx, cy = self.ip_small
        ys, xs = np.ogrid[int(cy - rad):int(cy + rad) + 1, int(cx - rad):int(cx + rad) + 1]
        h, w = labels.shape
        ys, xs = np.clip(ys, 0, h - 1), np.clip(xs, 0, w - 1)
        disc = (xs - cx) ** 2 + (ys - cy) ** 2 <= rad * rad
        found = labels[ys, xs][disc]
        found = found[found > 0]
        if not len(found):
            return 0
        return int(np.bincount(found).argmax())

    def _route(self, comp, offset):
        """Skeleton pixels of the component, ordered from the insertion point to the tip
        (small-image coordinates), or (None, reason)."""
        import cv2
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra
        from skimage.morphology import skeletonize

        skel = skeletonize(comp)
        ys, xs = np.nonzero(skel)
        if len(xs) < 3:
            return None, "the dark region at the insertion point is too small to be the robot"
        index = -np.ones(skel.shape, np.int64)
        index[ys, xs] = np.arange(len(xs))
        rows, cols, wts = [], [], []
        h, w = skel.shape
        for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
            yy, xx = ys + dy, xs + dx
            ok = (yy >= 0) & (yy < h) & (xx >= 0) & (xx < w)
            nb = np.full(len(xs), -1)
            nb[ok] = index[yy[ok], xx[ok]]
            sel = nb >= 0
            rows.append(np.nonzero(sel)[0])
            cols.append(nb[sel])
            wts.append(np.full(sel.sum(), np.hypot(dx, dy)))
        r, c, wt = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
        graph = coo_matrix((wt, (r, c)), shape=(len(xs), len(xs))).tocsr()
        pts = np.column_stack([xs, ys]).astype(float) + offset
        start = int(np.argmin(np.sum((pts - self.ip_small) ** 2, axis=1)))
        dist, pred = dijkstra(graph, directed=False, indices=start, return_predecessors=True)
        reach = np.isfinite(dist)
        tip = int(np.argmax(np.where(reach, dist, -1)))
        order = [tip]
        while order[-1] != start:
            order.append(int(pred[order[-1]]))
        route = pts[order[::-1]]
        # Branches: skeleton pixels farther from the route than the body's radius and a bit
        # (the skeleton of a clean body has only short spurs inside it).
        route_img = np.zeros(skel.shape, np.uint8)
        loc = np.round(route - offset).astype(int)
        route_img[loc[:, 1], loc[:, 0]] = 1
        far = cv2.distanceTransform(1 - route_img, cv2.DIST_L2, 3)
        spur = float(far[ys, xs].max()) * self.small_mm
        if spur > self.r_mm + 1.0:
            return None, f"the dark shape branches ({spur:.1f} mm off its main line): a crossing or a touching object"
        return route, None

    # ------------------------------------------------------------------ refinement
    def _refine(self, image, bg, route_small):
        """Two passes of cross-sections: along the skeleton, then along the first pass's
        centres (centred even where a reflection made a hole in the mask), then the tip
        and the fit."""
        st = self.settings
        route = np.vstack([self.ip, (route_small + 0.5) * SCALE - 0.5])  # from the insertion point
        first = self._sections(image, bg, route)
        if isinstance(first, str):
            return _refuse(first)
        tip, _ = self._tip(image, bg, *first["end"])
        route = np.vstack([self.ip, first["mid_px"][first["valid"]]] + ([tip[None]] if tip is not None else []))
        sec = self._sections(image, bg, route)
        if isinstance(sec, str):
            return _refuse(sec)
        pos = sec["along"][sec["valid"]]
        gaps = np.diff(np.concatenate([[0.0], pos]))
        worst = int(np.argmax(gaps))
        if gaps[worst] > st.max_gap_mm + PROFILE_STEP_MM:
            return _refuse(f"the body is hidden over {gaps[worst]:.1f} mm at {pos[worst] - gaps[worst]:.1f} mm "
                           f"from the insertion point (more than max_gap_mm {st.max_gap_mm:g})")
        tip, why = self._tip(image, bg, *sec["end"])
        if tip is None:
            return _refuse(why)
        cam = self.camera
        pts = np.vstack([cam.px_to_plane(self.ip[None]), sec["centres"][sec["tail"]], cam.px_to_plane(tip[None])])
        return self._fit(pts, sec["width_mm"])

    def _sections(self, image, ratio_bg, route_px):
        """Cross-sections every PROFILE_STEP_MM along a guide polyline (full-resolution px):
        a dict of the centres (px and mm), which are valid, their arc positions, the body's
        median width, and where to look for the tip; or the reason there are none."""
        from scipy.ndimage import gaussian_filter1d

        cam, st = self.camera, self.settings
        seg = np.linalg.norm(np.diff(route_px, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        step_px = PROFILE_STEP_MM / self.mm_px
        s = np.arange(0.0, arc[-1] + 1e-9, step_px * 0.5)
        guide = np.column_stack([np.interp(s, arc, route_px[:, 0]), np.interp(s, arc, route_px[:, 1])])
        guide = gaussian_filter1d(guide, sigma=max(1.0, 0.8 / (PROFILE_STEP_MM * 0.5)), axis=0, mode="nearest")
        tang = np.gradient(guide, axis=0)
        tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-9)
        guide, tang = guide[::2], tang[::2]
        # skip profiles at the sleeve's end: they start past a quarter of the radius
        keep = np.linalg.norm(guide - self.ip, axis=1) > 0.25 * self.r_mm / self.mm_px
        guide, tang = guide[keep], tang[keep]
        if len(guide) < 3:
            return "the robot is too short to be read"
        normal = np.column_stack([-tang[:, 1], tang[:, 0]])
        half = (self.r_mm + 0.9) / self.mm_px
        offs = np.arange(-half, half + 1e-9, SAMPLE_PX)
        ratio = self._sample_ratio(image, ratio_bg, guide[:, None, :] + offs[None, :, None] * normal[:, None, :])
        inner_sel = np.abs(offs) <= 0.5 * self.r_mm / self.mm_px
        outer_l = offs <= -(self.r_mm + 0.35) / self.mm_px
        outer_r = offs >= (self.r_mm + 0.35) / self.mm_px
        inner = np.percentile(ratio[:, inner_sel], 20, axis=1)
        lev_l = 0.5 * (inner + np.median(ratio[:, outer_l], axis=1))
        lev_r = 0.5 * (inner + np.median(ratio[:, outer_r], axis=1))
        c0 = len(offs) // 2
        # edges searched from outside in: a reflection inside the body cannot end them early
        ld = (c0 - _entry(ratio[:, :c0 + 1], lev_l)) * SAMPLE_PX  # distance from the guide, px
        rd = ((len(offs) - 1 - c0) - _entry(ratio[:, c0:][:, ::-1], lev_r)) * SAMPLE_PX
        dark = inner < st.dark_ratio
        valid = np.isfinite(ld) & np.isfinite(rd) & dark
        if valid.sum() < 3:
            return "no clean cross-section of the body (out of focus or not the robot)"
        e_l = guide - np.where(valid, ld, 0.0)[:, None] * normal
        e_r = guide + np.where(valid, rd, 0.0)[:, None] * normal
        both = cam.px_to_plane(np.vstack([e_l, e_r]))
        width = np.linalg.norm(both[len(guide):] - both[:len(guide)], axis=1)
        w_med = float(np.median(width[valid]))
        d = st.robot_diameter_mm
        if abs(w_med - d) > st.width_tolerance * d:
            return f"body width {w_med:.2f} mm, the robot's is {d:g} mm (out of focus or not the robot)"
        tol = max(0.15, 0.06 * d)
        full_ok = valid & (np.abs(width - w_med) < tol)
        # One edge hidden by a bright spot (glare, a bubble at the body's side): that side's
        # crossing comes early; the other edge, at its usual distance, still fixes the centre.
        scale = np.linalg.norm(cam.px_to_plane(guide + normal) - cam.px_to_plane(guide), axis=1)  # mm/px
        half_px = 0.5 * w_med / scale
        one = ~full_ok & np.isfinite(ld) & np.isfinite(rd) & dark
        one &= (ld + rd) < 2 * half_px - tol / scale  # narrower than the body: one side is cut
        # The intact side is where the neighbours' clean sections put the edge; the cut side
        # is short of it.
        if full_ok.sum() >= 2:
            idx = np.arange(len(guide))
            expect = np.interp(idx, idx[full_ok], 0.5 * (rd - ld)[full_ok])  # centre offset, px
        else:
            expect = np.zeros(len(guide))
        tol_px = tol / scale
        keep_l = one & (np.abs(ld - (half_px - expect)) < tol_px) & (rd < half_px + expect - tol_px)
        keep_r = one & (np.abs(rd - (half_px + expect)) < tol_px) & (ld < half_px - expect - tol_px)
        offset = np.where(full_ok, 0.5 * (rd - ld),
                          np.where(keep_r, rd - half_px, np.where(keep_l, half_px - ld, np.nan)))
        valid = np.isfinite(offset)
        mid_px = guide + np.where(valid, offset, 0.0)[:, None] * normal
        plane = cam.px_to_plane(np.vstack([self.ip[None], guide]))
        along = np.cumsum(np.linalg.norm(np.diff(plane, axis=0), axis=1))  # arc of each profile, mm
        if not valid.any():
            return "no clean cross-section of the body"
        # The last profiles may cross the rounded tip: the last half millimetre of them is
        # dropped, and the tip is looked for along the direction of the last 2 mm of centres.
        tail = valid & (along <= along[valid][-1] - 0.5)
        if tail.sum() < 2:
            tail = valid
        last = np.nonzero(tail)[0]
        return {"valid": valid, "tail": tail, "mid_px": mid_px, "centres": cam.px_to_plane(mid_px),
                "along": along, "width_mm": w_med, "end": self._end(mid_px[last], along[last], tang[last[-1]])}

    def _end(self, centres_px, along_mm, fallback_tang):
        """(last centre, direction, bend) of the body's end: a parabola through the last 3 mm
        of centres, its derivatives at the last one (the bend bounded to 1/3 mm^-1)."""
        near = along_mm >= along_mm[-1] - 3.0
        p = centres_px[near]
        if len(p) < 4:
            return centres_px[-1], fallback_tang / np.linalg.norm(fallback_tang), None
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        s -= s[-1]
        A = np.column_stack([np.ones_like(s), s, s * s])
        coef, *_ = np.linalg.lstsq(A, p, rcond=None)
        tang = coef[1] / max(np.linalg.norm(coef[1]), 1e-9)
        acc = 2 * coef[2]
        acc -= (acc @ tang) * tang  # the bend is across the body
        limit = self.mm_px / 3.0  # curvature 1/3 per mm, in px^-1
        if np.linalg.norm(acc) > limit:
            acc *= limit / np.linalg.norm(acc)
        return coef[0], tang, acc

    def _short(self, image, bg, box_small, comp) -> TrackResult:
        """A robot just out of the sleeve (reaching less than SHORT_MM): too short for cross
        sections (its rounded tip is most of it). Its tip is the body's pixel farthest from
        the insertion point, at full resolution and at the level half-way between the body
        and its surroundings; the shape is the one arc that leaves the clamp along the base's
        +z and ends there (a short free end bends at constant curvature)."""
        import cv2

        from ..arcs import resample_arcs

        cam = self.camera
        a, b, _ = cam.axes
        if 2 not in (a, b):
            return _refuse("the base's +z is not in the camera's plane: a short robot cannot be read")
        pad = int(np.ceil(1.0 / self.small_mm))
        h, w = bg.shape
        x0, y0, x1, y1 = box_small
        x0, y0, x1, y1 = max(x0 - pad, 0), max(y0 - pad, 0), min(x1 + pad, w), min(y1 + pad, h)
        X0, Y0, X1, Y1 = x0 * SCALE, y0 * SCALE, x1 * SCALE, y1 * SCALE
        grey = to_gray(image[Y0:Y1, X0:X1]).astype(np.float32)
        bgf = cv2.resize(bg[y0:y1, x0:x1], (X1 - X0, Y1 - Y0), interpolation=cv2.INTER_LINEAR)
        ratio = grey / bgf
        # only near the robot's component (anything else dark was refused already)
        near = np.zeros((y1 - y0, x1 - x0), np.uint8)
        bx0, by0 = box_small[0] - x0, box_small[1] - y0
        near[by0:by0 + comp.shape[0], bx0:bx0 + comp.shape[1]] = comp
        near = cv2.resize(cv2.dilate(near, np.ones((5, 5), np.uint8)), (X1 - X0, Y1 - Y0),
                          interpolation=cv2.INTER_NEAREST).astype(bool)
        inner = float(np.percentile(ratio[near], 2))
        outer = float(np.median(ratio[ratio > self.settings.dark_ratio])) if np.any(ratio > self.settings.dark_ratio) else 1.0
        ys, xs = np.nonzero((ratio < 0.5 * (inner + outer)) & near)
        if not len(xs):
            return _refuse("the dark region at the insertion point vanished at full resolution")
        d = np.hypot(xs + X0 - self.ip[0], ys + Y0 - self.ip[1])
        top = np.argsort(d)[-5:]  # a few farthest pixels: the apex, to a pixel
        tip = np.array([xs[top].mean() + X0, ys[top].mean() + Y0])
        origin, end = cam.px_to_base(np.array([self.ip, tip]))
        lateral_axis = a if b == 2 else b
        xq, zq = end[lateral_axis] - origin[lateral_axis], end[2] - origin[2]
        if zq <= 0:
            return _refuse("the short body points back into the sleeve")
        kappa = 2 * xq / (xq * xq + zq * zq)  # the arc tangent to +z at the origin through the tip
        theta = 2 * np.arctan2(xq, zq)
        length = float(theta / kappa) if abs(kappa) > 1e-9 else float(np.hypot(xq, zq))
        s_ = np.linspace(0.0, length, max(int(length / 0.05), 1) + 1)
        curve = np.repeat(origin[None], len(s_), axis=0)
        if abs(kappa) > 1e-9:
            curve[:, lateral_axis] += (1 - np.cos(kappa * s_)) / kappa
            curve[:, 2] += np.sin(kappa * s_) / kappa
        else:
            curve[:, 2] += s_
        return TrackResult(resample_arcs(curve, 1.0), None, length, curve, float("nan"), 0.0)

    def _sample_ratio(self, image, bg_small, where_px) -> np.ndarray:
        """Grey level over the local background at full-resolution points (..., 2)."""
        import cv2

        shape = where_px.shape[:-1]
        grid = shape if len(shape) == 2 else (1, -1)  # remap takes maps of < 32767 columns
        mx = where_px[..., 0].astype(np.float32).reshape(grid)
        my = where_px[..., 1].astype(np.float32).reshape(grid)
        vals = cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        gray = to_gray(vals).astype(np.float32).reshape(-1)
        bx = ((mx + 0.5) / SCALE - 0.5)
        by = ((my + 0.5) / SCALE - 0.5)
        bgv = cv2.remap(bg_small, bx, by, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).reshape(-1)
        return (gray / bgv).reshape(shape)

    def _tip(self, image, bg_small, last_px, tang, acc=None, reach_mm=None):
        """The tip: where the grey level along the body's continuation past the last clean
        profile (a parabola with the body's last direction ``tang`` and bend ``acc``, px^-1)
        crosses half-way between the body and what lies beyond it, found from the far end
        back (a reflection on the body cannot end it early)."""
        st = self.settings
        reach = (st.max_gap_mm + self.r_mm + 1.2 if reach_mm is None else reach_mm) / self.mm_px
        offs = np.arange(-0.5 * self.r_mm / self.mm_px, reach, SAMPLE_PX)
        acc = np.zeros(2) if acc is None else np.asarray(acc, float)
        line = last_px[None, :] + offs[:, None] * tang[None, :] + 0.5 * (offs**2)[:, None] * acc[None, :]
        w, h = self.camera.image_size_px
        inside = (line[:, 0] >= 0) & (line[:, 0] <= w - 1) & (line[:, 1] >= 0) & (line[:, 1] <= h - 1)
        if not inside.all():
            return None, "the tip is at the edge of the image"
        ratio = self._sample_ratio(image, bg_small, line)
        inner = np.percentile(ratio, 5)  # the body's level (a bubble may sit behind the last centre)
        if inner >= st.dark_ratio:
            return None, "the body is not seen past its last clear cross-section"
        outer = np.median(ratio[-int(0.6 / self.mm_px / SAMPLE_PX):])
        if outer < st.dark_ratio:
            return None, "the body runs on past its last clear cross-section (tip not found)"
        j = _entry(ratio[None, ::-1], np.array([0.5 * (inner + outer)]))[0]
        if not np.isfinite(j):
            return None, "tip not found"
        x = len(offs) - 1 - j  # fractional sample index of the tip
        i0 = int(np.clip(np.floor(x), 0, len(offs) - 2))
        tip = line[i0] + (x - i0) * (line[i0 + 1] - line[i0])
        margin = 1.0 / self.mm_px
        if not (margin <= tip[0] <= w - 1 - margin and margin <= tip[1] <= h - 1 - margin):
            return None, "the tip is at the edge of the image"
        beyond = line[i0:i0 + int(0.6 / self.mm_px / SAMPLE_PX)]
        raw = to_gray(_remap_points(image, beyond))
        if np.any(raw >= 250):
            return None, "a reflection hides the tip"
        return tip, None

    def _fit(self, pts_mm, width_mm) -> TrackResult:
        from scipy.interpolate import make_smoothing_spline

        from ..arcs import resample_arcs

        st = self.settings
        chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts_mm, axis=0), axis=1))])
        keep = np.concatenate([[True], np.diff(chord) > 1e-6])
        pts_mm, chord = pts_mm[keep], chord[keep]
        if len(pts_mm) < 5:
            return _refuse("too few clean cross-sections to fit a centerline")
        wts = np.ones(len(chord))
        wts[0], wts[-1] = 20.0, 4.0  # the insertion point is known; the tip is one measurement
        # smoothing over about 0.6 mm of arc (the penalty's length scale is (lam * spacing)^(1/4))
        lam = 0.6**4 / PROFILE_STEP_MM
        spl = [make_smoothing_spline(chord, pts_mm[:, k], w=wts, lam=lam) for k in range(2)]
        resid = np.linalg.norm(np.column_stack([f(chord) for f in spl]) - pts_mm, axis=1)
        # A centre far off the others' curve (a section a reflection misled) is dropped and
        # the curve fitted again, at most a tenth of them and never a stretch longer than a gap.
        limit = max(0.1, 4.0 * 1.4826 * float(np.median(resid[1:-1])))
        bad = resid > limit
        bad[0] = bad[-1] = False
        if bad.any():
            if bad.sum() > 0.1 * len(bad):
                return _refuse(f"{int(bad.sum())} of {len(bad)} cross-sections lie off the body's curve")
            kept = chord[~bad]
            if np.max(np.diff(kept)) > st.max_gap_mm + PROFILE_STEP_MM:
                return _refuse("the body's curve is broken over more than max_gap_mm")
            pts_mm, chord, wts = pts_mm[~bad], kept, wts[~bad]
            spl = [make_smoothing_spline(chord, pts_mm[:, k], w=wts, lam=lam) for k in range(2)]
            resid = np.linalg.norm(np.column_stack([f(chord) for f in spl]) - pts_mm, axis=1)
        rms = float(np.sqrt(np.mean(resid[1:-1] ** 2)))
        if rms > st.max_fit_rms_mm:
            return _refuse(f"the centres scatter {rms:.2f} mm about a smooth curve (more than "
                           f"max_fit_rms_mm {st.max_fit_rms_mm:g})")
        dense_s = np.linspace(0.0, chord[-1], max(int(chord[-1] / 0.05), 2) + 1)
        dense = np.column_stack([f(dense_s) for f in spl])
        dense[0] = pts_mm[0]
        curve = self.camera.plane_to_base(dense)
        length = float(np.sum(np.linalg.norm(np.diff(curve, axis=0), axis=1)))
        points = resample_arcs(curve, 1.0)
        return TrackResult(points, None, length, curve, width_mm, rms)


def _entry(profiles, level) -> np.ndarray:
    """Per row, the sub-sample index where the profile, bright at its start, first falls
    below ``level`` (NaN if it never does or starts dark)."""
    below = profiles < level[:, None]
    first = np.argmax(below, axis=1)
    found = below[np.arange(len(first)), first] & (first > 0)
    out = np.full(len(first), np.nan)
    i = np.nonzero(found)[0]
    k = first[i]
    a, b = profiles[i, k - 1], profiles[i, k]
    out[i] = (k - 1) + (a - level[i]) / np.where(a - b == 0, 1, a - b)
    return out


def _remap_points(image, pts):
    import cv2

    mx = pts[:, 0].astype(np.float32).reshape(1, -1)
    my = pts[:, 1].astype(np.float32).reshape(1, -1)
    return cv2.remap(image, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
