"""Small hand-written solutions shared by the replay, simulate, rig and camera tests:
nothing is solved, so the tests that use them stay short."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from mcr_opt.replay.chain import ChainDesign
from mcr_opt.solution import load_solution

# --- a 2 x 10 mm robot (paper's section and moduli) and a bending schedule -------------------
N, L = 2, 10e-3
I_BEND = math.pi * (2e-3) ** 4 / 64
K = np.array([500e3 * I_BEND, 500e3 * I_BEND, 10000e3 * 2 * I_BEND]) / L
M_LINK = 100e3 * math.pi * ((2e-3) ** 2 - (1e-3) ** 2) / 4 * L
MOMENTS = np.array([[0.0, 0.0, M_LINK], [M_LINK * 0.6, 0.0, M_LINK * 0.8]])
ROWS = [(1e-3 * i, [4e-3 * i / 20, 0.0, 1e-3]) for i in range(1, 21)]  # 1 mm rows, field ramps to 4 mT


def solution_doc(rows=ROWS):
    return {
        "format": "mcr-opt/solution", "version": 1, "problem": "two-link",
        "robot": {"n_links": N, "link_length_m": L,
                  "joint_stiffness_Nm_per_rad": np.tile(K, (N, 1)).tolist(),
                  "magnetization_Am2": MOMENTS.tolist()},
        "base_frame": {"origin_m": [0, 0, 0], "rotation": np.eye(3).tolist()},
        "path": {"link_points_m": [[0, 0, 0], [0, 0, L], [0, 0, 2 * L]]},
        "schedule": [{"insertion_m": s, "field_T": list(B)} for s, B in rows],
    }


def design():
    return ChainDesign(L, np.tile(K, (N, 1)), MOMENTS.copy())


def small_solution(tmp_path: Path) -> Path:
    """A 2-link planar robot, 20 rows at 1 mm, a field that bends it in the x-z plane:
    quick to replay, so the end-to-end tests stay short."""
    l, n = 0.01, 2
    k = [[3.93e-5, 3.93e-5, 1.57e-3]] * n
    m = [[0.0, 0.0, 2.0e-3], [1.5e-3, 0.0, 1.5e-3]]
    rows = [{"insertion_m": 0.001 * (r + 1), "field_T": [0.004 + 0.0002 * r, 0.0, 0.006]} for r in range(20)]
    doc = {"format": "mcr-opt/solution", "version": 1, "problem": "small",
           "base_frame": {"origin_m": [0, 0, 0], "rotation": np.eye(3).tolist()},
           "robot": {"n_links": n, "link_length_m": l, "joint_stiffness_Nm_per_rad": k, "magnetization_Am2": m},
           "path": {"link_points_m": [[0, 0, 0], [0, 0, 0.01], [0.004, 0, 0.019]]},
           "insertion": {"increment_m": 0.001, "rate_hz": 2.0}, "schedule": rows}
    path = tmp_path / "small.json"
    path.write_text(json.dumps(doc))
    return path


def design_of(path) -> tuple[ChainDesign, object]:
    sol = load_solution(path)
    return ChainDesign(sol.link_length_m, sol.joint_stiffness, sol.moments_body_Am2, sol.base_rotation,
                       sol.base_origin_m), sol


