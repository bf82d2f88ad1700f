"""Path planning: round trips, minimum-energy twist, bad centerline files (issue 3)."""

from __future__ import annotations

import numpy as np
import pytest

from mcr_opt.cli import main
from mcr_opt.model import chain_points
from mcr_opt.planning import plan_points
from mcr_opt.planning.synthetic import chain_cloud
from mcr_opt.planning.twist import min_energy_joint_angles
from mcr_opt.robot import Robot

ROUND_TRIP_DEG = 0.5  # the tolerance on every joint angle
K_ANISO = Robot(5, 0.01, 2e-3, 0.0, 1.0, (500e3, 500e3, 10000e3)).joint_stiffness
K_ISO = Robot(5, 0.01, 2e-3, 0.0, 1.0, (500e3, 500e3, 250e3)).joint_stiffness  # Ez Iz = Ex Ix


def _about_y(deg):
    q = np.zeros((len(deg), 3))
    q[:, 1] = np.radians(deg)
    return q


def _min_energy(q, link_mm, k):
    """The minimum strain energy joint array with the same link points as q."""
    pts = chain_points(q, link_mm)
    q_star, _ = min_energy_joint_angles(np.diff(pts, axis=0), k)
    assert np.allclose(chain_points(q_star, link_mm), pts, atol=1e-9)
    return q_star


PLANAR_5 = _about_y([0, 30, 50, 60, 40])
PLANAR_8 = _about_y([5, -15, -35, -20, 10, 35, 25, -10])
NONPLANAR_5 = np.radians([[0, 0, 0], [20, 15, 0], [-10, 30, 0], [25, -20, 0], [-15, 25, 0]])
NONPLANAR_8 = np.radians([[5, -5, 0], [15, 20, 0], [-20, 10, 0], [10, 30, 0],
                          [25, -10, 0], [-10, -25, 0], [20, 15, 0], [-15, 20, 0]])

CASES = {  # name: (joint angles, cloud options)
    "planar5-dense": (PLANAR_5, dict(n_samples=600, noise_mm=0.03, extend_mm=3.0)),
    "planar5-sparse": (PLANAR_5, dict(n_samples=25, noise_mm=0.01, extend_mm=3.0)),
    "planar5-ends-at-tip": (PLANAR_5, dict(n_samples=500, noise_mm=0.02, extend_mm=0.0)),
    "planar8-dense": (PLANAR_8, dict(n_samples=900, noise_mm=0.03, extend_mm=3.0)),
    "nonplanar5-dense": (NONPLANAR_5, dict(n_samples=600, noise_mm=0.03, extend_mm=3.0)),
    "nonplanar8-dense": (NONPLANAR_8, dict(n_samples=900, noise_mm=0.03, extend_mm=3.0)),
    "nonplanar8-sparse": (NONPLANAR_8, dict(n_samples=45, noise_mm=0.01, extend_mm=3.0)),
}


@pytest.mark.parametrize("name", sorted(CASES))
@pytest.mark.parametrize("seed", [0, 1])
def test_round_trip(name, seed):
    """Joint angles -> link points -> resampled, noisy, shuffled cloud -> plan -> the angles."""
    q, opts = CASES[name]
    q_ref = _min_energy(q, 10.0, K_ANISO)  # the planner's answer for exact link points
    pts, cloud = chain_cloud(q_ref, 10.0, rng=seed, **opts)
    cloud = cloud[np.random.default_rng(seed + 100).permutation(len(cloud))]
    result = plan_points(cloud, len(q), 0.01, K_ANISO)
    err = np.abs(result.joint_angles_deg - np.degrees(q_ref))
    assert err.max() < ROUND_TRIP_DEG, (name, seed, np.round(err, 3))
    assert np.abs(np.linalg.norm(np.diff(result.link_points_mm, axis=0), axis=1) - 10.0).max() < 1e-9
    assert result.chain_error_mm < 1e-9


def test_planar_path_has_no_twist_with_anisotropic_k():
    pts, cloud = chain_cloud(PLANAR_5, 10.0, n_samples=500, noise_mm=0.05, rng=3, extend_mm=3,
                             planar_normal=[0, 1, 0])
    result = plan_points(cloud, 5, 0.01, K_ANISO)
    assert np.abs(result.joint_angles_deg[:, [0, 2]]).max() < 1e-6
    # a plane through the z axis at 35 deg: the bends share qx and qy, and the x-y-z
    # Euler coupling leaves a small (second-order), not a zero, minimum-energy twist
    c, s = np.cos(np.radians(35)), np.sin(np.radians(35))
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    result = plan_points(cloud @ rz.T, 5, 0.01, K_ANISO)
    assert np.abs(result.joint_angles_deg[:, 2]).max() < 0.5


def test_twist_is_global_minimum_and_exact():
    """Exact link points: the chain is reproduced and no random twist does better."""
    rng = np.random.default_rng(7)
    for k in (K_ANISO, K_ISO):
        q0 = rng.uniform(-0.7, 0.7, (6, 3))
        pts = chain_points(q0, 10.0)
        q, _ = min_energy_joint_angles(np.diff(pts, axis=0), k)
        assert np.allclose(chain_points(q, 10.0), pts, atol=1e-9)
        energy = 0.5 * np.sum(q**2 @ k)
        assert energy <= 0.5 * np.sum(q0**2 @ k) + 1e-15
        from mcr_opt.planning.twist import _Chain, transport_frames

        chain = _Chain(transport_frames(np.diff(pts, axis=0)), k)
        trials = [chain.energy(phi) for phi in rng.uniform(-np.pi, np.pi, (300, 6))]
        assert energy <= min(trials) * (1 + 1e-12)  # _Chain with raw k: energies in J


# ----------------------------------------------------------------------------- bad input
GOOD_ROWS = "\n".join(f"{x:.3f},0,{z:.3f}" for x, z in
                      zip(np.zeros(60), np.linspace(0, 59, 60)))


def _plan(tmp_path, text, capsys, links=5):
    csv = tmp_path / "duct.csv"
    csv.write_text(text)
    out = tmp_path / "out" / "path.toml"
    code = main(["plan", str(csv), "--links", str(links), "--link-length-mm", "10",
                 "--moduli-kPa", "500", "500", "10000", "-o", str(out)])
    err = capsys.readouterr().err.strip()
    return code, err, out


@pytest.mark.parametrize("text, where, what", [
    ("x_mm,z_mm\n0,0\n0,1\n0,2\n0,3\n", "line 1", "y_mm"),
    ("x_mm,y_mm,z_mm\n" + GOOD_ROWS.replace("0.000,0,16.000", "0.000,nan,16.000"), "line 18, column y_mm", "finite"),
    ("x_mm,y_mm,z_mm\n0,0,0\n0,0,1\n0,abc,2\n0,0,3\n0,0,4\n", "line 4, column y_mm", "not a number"),
    ("x_mm,y_mm,z_mm\n0,0,0\n0,0,1\n0,0\n", "line 4", "fields"),
    ("x_mm,y_mm,z_mm\n0,0,0\n0,0,1\n0,0,2\n", "rows", "at least"),
    ("x_mm,y_mm,z_mm\n" + "\n".join(f"0,0,{z}" for z in range(31)) + "\n", "rows", "shorter"),
])
def test_bad_csv_exits_2_naming_file_and_line(tmp_path, capsys, text, where, what):
    code, err, out = _plan(tmp_path, text, capsys)
    assert code == 2
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert err.startswith(str(tmp_path / "duct.csv") + f": {where}:"), err
    assert what in err
    assert not out.exists() and not (out.parent / "path.png").exists()


def test_plan_command_writes_a_pasteable_path_table(tmp_path, capsys):
    import tomllib

    pts, cloud = chain_cloud(PLANAR_5, 10.0, n_samples=400, noise_mm=0.02, rng=5, extend_mm=3)
    text = "x_mm,y_mm,z_mm\n" + "\n".join(",".join(f"{v:.4f}" for v in p) for p in cloud)
    code, err, out = _plan(tmp_path, text, capsys)
    assert code == 0, err
    table = tomllib.loads(out.read_text())
    assert set(table) == {"path"} and set(table["path"]) == {"joint_angles_deg"}
    assert np.abs(np.array(table["path"]["joint_angles_deg"]) - np.degrees(PLANAR_5)).max() < ROUND_TRIP_DEG
    assert (out.parent / "path.png").stat().st_size > 10_000
