"""``mcr-opt tray``: a closed, printable solid whose slots hold each link at its designed
angle to the magnetizer's field, measured back from the STL's own facets."""

import json
import math

import numpy as np
import pytest
import trimesh

from mcr_opt.as_built.tray import SECTIONS, link_rotation, slot_poses
from mcr_opt.cli import main
from small_solutions import solution_doc


def _solution(tmp_path, moments):
    doc = solution_doc()
    doc["robot"]["magnetization_Am2"] = np.asarray(moments).tolist()
    doc["robot"]["diameter_m"] = 2e-3
    path = tmp_path / "solution.json"
    path.write_text(json.dumps(doc))
    return path


def measured_axis(mesh, y_centre, half_width):
    """The axis of the cylindrical facets within a slot's band of Y: the direction normal
    to the most facet normals (the bottom of a slot is a half cylinder)."""
    centres = mesh.triangles_center
    lo, hi = mesh.bounds
    outside = np.any(np.isclose(centres, lo, atol=1e-6) | np.isclose(centres, hi, atol=1e-6), axis=1)
    band = (np.abs(centres[:, 1] - y_centre) < half_width) & ~outside
    # distinct facet directions: a plane counts once however it is triangulated, the
    # cylinder's facets each once
    normals = np.unique(np.round(mesh.face_normals[band & (np.abs(mesh.face_normals[:, 2]) < 0.999)], 5), axis=0)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    # the slot's ends are swept up vertically (facets with horizontal normals, about a
    # vertical axis): a tilted slot is measured on its other facets; a vertical one
    # (no other facets) on its wall's, spread around the vertical
    tilted = normals[np.abs(normals[:, 2]) > 1e-4]
    if len(tilted) < SECTIONS // 3:
        angles = np.sort(np.arctan2(normals[:, 1], normals[:, 0]))
        assert np.max(np.diff(np.r_[angles, angles[0] + 2 * np.pi])) < np.radians(30)  # all the way round
        return np.array([0.0, 0.0, 1.0])
    normals = tilted
    best, score = None, -1
    rng = np.random.default_rng(0)
    for _ in range(400):
        i, j = rng.choice(len(normals), 2, replace=False)
        axis = np.cross(normals[i], normals[j])
        if np.linalg.norm(axis) < 0.2:
            continue
        axis /= np.linalg.norm(axis)
        count = int(np.sum(np.abs(normals @ axis) < 0.01))
        if count > score:
            best, score = axis, count
    assert score >= SECTIONS // 3, score  # a half cylinder's facets at least
    return best if best[0] >= 0 else -best


@pytest.mark.parametrize("moments", [
    [[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]],  # along the axis, and 36.9 deg off it in the body x-z plane
    [[0.3, -0.5, -0.812], [-1.0, 0.0, 0.02]],  # spatial, nearly anti-axial; nearly normal to the axis
])
def test_slots_hold_each_link_at_its_designed_angle(tmp_path, moments):
    sol = _solution(tmp_path, np.asarray(moments) * 3e-3)
    out = tmp_path / "tray.stl"
    assert main(["tray", str(sol), "-o", str(out)]) == 0
    mesh = trimesh.load(out)
    assert mesh.is_watertight and mesh.is_volume and mesh.volume > 0
    u = np.asarray(moments, dtype=float)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    for pose, ui in zip(slot_poses(u, 10.0, 2.0), u):
        axis = measured_axis(mesh, pose.centre[1], 1.1)
        designed = math.degrees(math.acos(ui[2]))  # the link's axis against its magnetization
        measured = math.degrees(math.acos(np.clip(abs(axis[2]), 0, 1)))
        assert measured == pytest.approx(min(designed, 180 - designed), abs=0.3)
        # and the field (+Z) holds the designed direction: Q u = Z with Q's axis the measured one
        Q = link_rotation(ui)
        assert np.allclose(Q @ ui, [0, 0, 1], atol=1e-12) and np.allclose(Q.T @ Q, np.eye(3), atol=1e-12)
        assert abs(abs(Q[:, 2] @ axis) - 1) < 1e-4


def test_a_solution_without_a_diameter_is_refused(tmp_path, capsys):
    doc = solution_doc()
    path = tmp_path / "s.json"
    path.write_text(json.dumps(doc))
    assert main(["tray", str(path), "-o", str(tmp_path / "t.stl")]) == 2
    assert "robot.diameter_m" in capsys.readouterr().err
    assert not (tmp_path / "t.stl").exists()
