"""The magnetizing tray (``mcr-opt tray``, docs/as_built.md, "Building it to the design").

Each link is magnetized to saturation in a uniform field; the tray holds it so that its
designed body-frame direction ``u`` lies along that field. Conventions (mm, tray frame):
the magnetizer's field is along the tray's +Z (its top face towards the field's north);
link i lies in its own slot, the slots side by side along +Y (link 0 at the smallest Y),
its axis in the slot's X-Z plane at the angle ``alpha = acos(u_z)`` from +Z, its distal
end (body +z) along ``(sin alpha, 0, cos alpha)``. A link's roll about its axis is set
by a groove along the slot's wall where the link's body +x line must lie (the reference
line a link carries from its mould), or its body -x line where +x faces the open top
(``SlotPose.groove_side``; ``mcr-opt tray`` prints which); i + 1 notches on the top face,
beyond the slot's distal end, give its index. Each slot is the link's cylinder (with a clearance) swept up
through the top face, so a link drops in from above whatever its angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..model import smallest_rotation

FIELD_AXIS = np.array([0.0, 0.0, 1.0])
CLEARANCE_MM = 0.15  # radial, for a printed slot to take a cast link
FLOOR_MM = 1.5  # material under the deepest link
SIDE_MM = 2.5  # material between slots and at the tray's edges
GROOVE_MM = (0.5, 0.4)  # the roll groove's width and depth
NOTCH_MM = 0.8
SECTIONS = 48  # facets of a slot's cylinder


@dataclass(frozen=True)
class SlotPose:
    """Where link i sits in the tray: its axis, the centre of its cylinder, its roll line."""

    index: int
    axis: np.ndarray  # unit, the link's body +z in the tray
    centre: np.ndarray  # mm
    roll: np.ndarray  # unit, the link's body +x in the tray (normal to the axis)
    alpha_deg: float  # angle between the link's axis and the field
    groove_side: str = "+x"  # the body line the groove marks: +x, or -x where +x faces the open top

    @property
    def groove(self) -> np.ndarray:
        """Unit, from the axis to the groove: the body +x line, or -x where +x faces up
        (into the slot's open sweep, where no wall is left to cut it in)."""
        return self.roll if self.groove_side == "+x" else -self.roll


def link_rotation(u) -> np.ndarray:
    """Q (tray <- body) with Q u = +Z and Q e_z in the tray's X-Z plane at x >= 0."""
    u = np.asarray(u, dtype=float) / np.linalg.norm(u)
    alpha = math.acos(float(np.clip(u[2], -1.0, 1.0)))
    a = np.array([math.sin(alpha), 0.0, math.cos(alpha)])
    if math.sin(alpha) < 1e-9:  # magnetized along the axis: any roll holds; keep body x along tray X
        return np.diag([1.0, 1.0, 1.0]) if u[2] > 0 else np.diag([1.0, -1.0, -1.0])
    n_body = (u - u[2] * np.array([0.0, 0.0, 1.0])) / math.sin(alpha)
    n_tray = (FIELD_AXIS - math.cos(alpha) * a) / math.sin(alpha)
    body = np.column_stack([n_body, np.cross([0.0, 0.0, 1.0], n_body), [0.0, 0.0, 1.0]])
    tray = np.column_stack([n_tray, np.cross(a, n_tray), a])
    return tray @ body.T


def slot_poses(directions, link_length_mm: float, diameter_mm: float) -> list[SlotPose]:
    """The pose of every link in the tray (see the module doc)."""
    r = diameter_mm / 2 + CLEARANCE_MM
    poses, y = [], SIDE_MM + r
    for i, u in enumerate(np.asarray(directions, dtype=float)):
        Q = link_rotation(u)
        a, roll = Q[:, 2], Q[:, 0]
        alpha = math.degrees(math.acos(float(np.clip(a[2], -1.0, 1.0))))
        # the cylinder's lowest point at FLOOR_MM: its half-extent below the centre
        drop = 0.5 * link_length_mm * abs(a[2]) + r * math.sqrt(max(0.0, 1.0 - a[2] ** 2))
        half_x = 0.5 * link_length_mm * abs(a[0]) + r * math.sqrt(max(0.0, 1.0 - a[0] ** 2))
        side = "-x" if roll[2] > 1e-9 else "+x"
        poses.append(SlotPose(i, a, np.array([SIDE_MM + half_x, y, FLOOR_MM + drop]), roll, alpha, side))
        y += 2 * r + SIDE_MM
    return poses


def tray_mesh(directions, link_length_mm: float, diameter_mm: float):
    """The tray as one closed trimesh solid (mm), and its slot poses."""
    import trimesh

    poses = slot_poses(directions, link_length_mm, diameter_mm)
    r = diameter_mm / 2 + CLEARANCE_MM
    tops = [p.centre[2] + 0.5 * link_length_mm * abs(p.axis[2]) + r for p in poses]
    height = max(tops) + 1.0
    width_x = max(2 * p.centre[0] for p in poses) + 1.0 + 1.5 * NOTCH_MM * (len(poses) + 1) + SIDE_MM
    width_y = poses[-1].centre[1] + r + SIDE_MM
    block = trimesh.creation.box(extents=(width_x, width_y, height))
    block.apply_translation((width_x / 2, width_y / 2, height / 2))
    cuts = []
    for p in poses:
        cuts.append(_swept_cylinder(p, link_length_mm, r, height))
        cuts.append(_groove(p, link_length_mm, r))
        cuts += _notches(p, link_length_mm, r, height)
    cut = trimesh.boolean.union(cuts, engine="manifold")
    tray = trimesh.boolean.difference([block, cut], engine="manifold")
    return tray, poses


def _cylinder(pose: SlotPose, length: float, radius: float, lift: float = 0.0):
    import trimesh

    cyl = trimesh.creation.cylinder(radius=radius, height=length, sections=SECTIONS)
    T = np.eye(4)
    T[:3, :3] = smallest_rotation([0.0, 0.0, 1.0], pose.axis)  # the cylinder's +z along the link's axis
    T[:3, 3] = pose.centre + np.array([0.0, 0.0, lift])
    cyl.apply_transform(T)
    return cyl


def _swept_cylinder(pose: SlotPose, length: float, radius: float, height: float):
    """The link's cylinder and everything above it to past the top face (a convex slot)."""
    import trimesh

    low = _cylinder(pose, length, radius)
    high = _cylinder(pose, length, radius, lift=height + 2 * length)
    return trimesh.convex.convex_hull(np.vstack([low.vertices, high.vertices]))


def _groove(pose: SlotPose, length: float, radius: float):
    """A thin bar along the slot's wall on the side of the link's marked body line."""
    import trimesh

    width, depth = GROOVE_MM
    bar = trimesh.creation.box(extents=(width, 2 * depth, length))
    T = np.eye(4)
    side = pose.groove
    frame = np.column_stack([np.cross(pose.axis, side), side, pose.axis])
    T[:3, :3] = frame
    T[:3, 3] = pose.centre + side * radius
    bar.apply_transform(T)
    return bar


def _notches(pose: SlotPose, length: float, radius: float, height: float) -> list:
    """index + 1 small cubes cut into the top face beyond the slot's distal end (+X side)."""
    import trimesh

    out = []
    # the slot's opening reaches the cylinder's whole extent along X (it is swept straight up)
    half_x = 0.5 * length * abs(pose.axis[0]) + radius * math.sqrt(max(0.0, 1.0 - pose.axis[0] ** 2))
    x0 = pose.centre[0] + half_x + 1.0 + NOTCH_MM / 2
    for k in range(pose.index + 1):
        cube = trimesh.creation.box(extents=(NOTCH_MM, NOTCH_MM, NOTCH_MM))
        cube.apply_translation((x0 + k * 1.5 * NOTCH_MM, pose.centre[1], height))
        out.append(cube)
    return out
