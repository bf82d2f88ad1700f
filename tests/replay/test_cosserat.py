"""The Cosserat rod replay against closed forms and the chain (docs/cosserat.md).

- a cantilever under a tip couple: the bending moment is the couple everywhere, so the
  curvature is uniform, M / EI (the couple here is a magnetized tip element's m x B at
  the tip's final angle, so M is read from that angle);
- the magnetic elastica of an axially magnetized cantilever in a transverse field: the
  tip angle from scipy's solve_bvp (the chain's own reference, tests/replay/test_replay.py)
  and from the chain at fine segmentation;
- a straight rod lying on a rigid wall under its weight, pushed along it: the push the
  sleeve must give is Coulomb's mu w L (the force balance of the sliding rod), and at
  rest every node's friction is within its cone;
- the chain and the rod on a small shipped-style design: the same points.

The rods are short and coarse so that the module stays well under the test budget;
numba compiles PyElastica's kernels once per machine (cached on disk), measured in
docs/cosserat.md. The full side-by-side on the ducts is benchmarks/cosserat_vs_chain.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mcr_opt.environment import Environment
from mcr_opt.lumen import Lumen
from mcr_opt.replay.contact import lumen_contact
from mcr_opt.replay.cosserat import CosseratReplayer, RodDesign, replay_rod
from mcr_opt.replay.chain import ChainDesign, replay
from mcr_opt.replay.wall_friction import WallFriction

from replay.test_replay import elastica_tip_angle  # the chain's own continuum reference (solve_bvp)

D, DC, MAG = 2e-3, 1e-3, 100e3
EX, EZ = 500e3, 10000e3
AREA = math.pi * (D**2 - DC**2) / 4
I_BEND = math.pi * D**4 / 64
RHO = 1870.0
CLOSED_FORM_RTOL = 0.01  # the brief: closed forms within 1 %


def design(n_links, link_m, moment_dir=(0.0, 0.0, 1.0), magnetized=None, weight=(0.0, 0.0, 0.0)):
    k = np.array([EX * I_BEND, EX * I_BEND, EZ * 2 * I_BEND]) / link_m
    u = np.asarray(moment_dir, float) / np.linalg.norm(moment_dir)
    m = np.tile(MAG * AREA * link_m * u, (n_links, 1))
    if magnetized is not None:
        m[[i for i in range(n_links) if i not in magnetized]] = 0.0
    return ChainDesign(link_m, np.tile(k, (n_links, 1)), m, weight_N_per_m=np.asarray(weight, float))


def rows(length_m, inc_m, field):
    n = int(round(length_m / inc_m))
    return [(inc_m * i, np.asarray(field, float)) for i in range(1, n + 1)]


def tip_angle_xz(points):
    """Angle of the last chord in the x-z plane, from +z toward +x [rad]."""
    d = points[-1] - points[-2]
    return math.atan2(d[0], d[2])


def test_tip_couple_gives_uniform_curvature_M_over_EI():
    # 4 links of 5 mm, one element each; only the tip element magnetized, along its axis,
    # in a field along x: a tip couple |m x B| = m B sin(90 deg - theta_tip), no forces
    des = design(4, 5e-3, magnetized=[3])
    B = 3e-3
    sched = rows(20e-3, 5e-3, [0, 0, 0]) + [(20e-3, np.array([B * j / 3, 0, 0])) for j in range(1, 4)]
    rod = CosseratReplayer(RodDesign(des, D, RHO), segments_per_link=1)
    for s, b in sched:
        frame = rod.row(s, b)
    assert frame.stable
    theta = tip_angle_xz(frame.points_m)
    M = MAG * AREA * 5e-3 * B * math.cos(theta)  # |m x B| at the tip's angle
    # the rod's curvature at its Voronoi nodes (material frame, bending about d2 = y)
    kappa = rod.rod.kappa[1, -3:]  # the three free interior nodes
    assert np.allclose(kappa, M / (EX * I_BEND), rtol=CLOSED_FORM_RTOL), (kappa, M / (EX * I_BEND))
    # and the shape is the circular arc: the tip element's angle is kappa times the arc
    # to its midpoint (the clamp at the insertion point, docs/cosserat.md "The clamp")
    assert theta == pytest.approx(M / (EX * I_BEND) * (20e-3 - 2.5e-3), rel=CLOSED_FORM_RTOL)


ELASTICA_L = 20e-3
ELASTICA_Q = 3.0  # q = M A B L^2 / (E I): tip angle about 56 deg


@pytest.fixture(scope="module")
def elastica():
    B = ELASTICA_Q * EX * I_BEND / (MAG * AREA * ELASTICA_L**2)
    des = design(2, 10e-3)  # axial magnetization
    sched = rows(ELASTICA_L, 2e-3, [0, 0, 0]) + [(ELASTICA_L, np.array([B * j / 4, 0, 0])) for j in range(1, 5)]
    rod, _ = replay_rod(RodDesign(des, D, RHO), sched, 10)
    chain = replay(des, [(ELASTICA_L, np.array([B * j / 4, 0, 0])) for j in range(1, 5)], 50,
                   start_inserted_m=ELASTICA_L)
    return rod, chain


def test_magnetic_elastica_matches_the_boundary_value_solve(elastica):
    rod, _ = elastica
    ref = elastica_tip_angle(ELASTICA_Q, math.pi / 2)
    assert rod.frames[-1].stable
    assert tip_angle_xz(rod.frames[-1].points_m) == pytest.approx(ref, rel=CLOSED_FORM_RTOL)


def test_magnetic_elastica_matches_the_fine_chain(elastica):
    rod, chain = elastica
    # the chain at 50 segments per link: points every 0.2 mm; the rod's 1 mm stations are every fifth
    cp = chain.frames[-1].points_m[::5]
    rp = rod.frames[-1].points_m
    assert len(cp) == len(rp)
    assert tip_angle_xz(rp) == pytest.approx(tip_angle_xz(chain.frames[-1].points_m), rel=CLOSED_FORM_RTOL)
    assert np.max(np.linalg.norm(rp - cp, axis=1)) < CLOSED_FORM_RTOL * ELASTICA_L


def test_rod_pushed_along_a_rigid_wall_needs_mu_times_the_normal_force():
    """A straight rod whose surface lies on a rigid wall (the tube's centerline offset so the
    wall is tangent to the sleeve's line), pressed onto it by its weight w per length and
    pushed along it. Sliding, the push the sleeve passes to the free rod (PyElastica's
    internal forces) balances Coulomb's mu sum F_n; the wall carries the free rod's weight
    but for what the clamp holds up near the sleeve; stopped, every node sticks."""
    mu, g = 0.3, 9.81
    env = Environment((g, 0.0, 0.0), RHO, 0.0)  # toward the wall at x = +r
    w = env.weight_N_per_m(D)
    des = design(1, 12e-3, magnetized=[], weight=w)
    R = 1.5e-3
    c = R - D / 2  # the centerline's offset: the wall passes through the rod's surface at x = +r
    path = np.array([[-c, 0, 0], [-c, 0, 12e-3]])
    lumen = Lumen(np.full(2, R), 0.0, wall="rigid")
    contact = lumen_contact(lumen, path, D, EX * I_BEND)
    rod = CosseratReplayer(RodDesign(des, D, RHO), segments_per_link=6, contact=contact, friction=mu)
    for s in (4e-3, 8e-3):
        rod.row(s, np.zeros(3))
    r, state = rod.rod, rod.state
    push, normal, weight = [], [], []
    # slowly (2 mm in 80 ms; at 4x the speed the balance is off by 4 %, the rod's inertia)
    s0, n = state.insertion_m, int(0.08 / rod.dt)
    state.rate_m_per_s = 2e-3 / (n * rod.dt)
    for j in range(1, n + 1):
        state.insertion_m = s0 + 2e-3 * j / n
        rod._run(rod.dt)
        if j > n // 2:  # sliding steadily
            free = rod._free_nodes()
            push.append(float(np.sum(r.internal_forces[2, free])))
            normal.append(float(np.sum(rod.wall.f_n)))
            weight.append(float(np.linalg.norm(w)) * (np.count_nonzero(free) - 0.5) * rod.dl)
    state.rate_m_per_s = 0.0
    # time means: the push excites the rod's axial modes, which the damper leaves ringing
    assert np.mean(push) == pytest.approx(mu * np.mean(normal), rel=CLOSED_FORM_RTOL)
    assert 0.8 < np.mean(normal) / np.mean(weight) <= 1.0 + 1e-6
    # at rest it sticks: every touching node's friction within mu times its normal force
    assert rod._relax(rod._set_damping(state.insertion_m))
    assert np.all(rod.wall.f_t <= mu * rod.wall.f_n * (1 + 1e-9))
    assert np.any(rod.wall.f_t > 0.1 * mu * rod.wall.f_n)  # and holds some friction there


def test_friction_stick_and_slip_of_one_node():
    """The Cundall-Strack law on one node pressed into a rigid flat-enough wall: a
    tangential move below mu delta sticks elastically (F_t = k_t ell u), beyond it slips
    (F_t = mu F_n, opposite to the motion)."""
    path = np.array([[0, 0, 0], [0, 0, 0.1], [0, 0, 0.2]])
    lumen = Lumen(np.full(3, 2e-3), 0.0, wall="rigid")
    c = lumen_contact(lumen, path, D, EX * I_BEND)
    mu = 0.2
    wf = WallFriction(c.tube, c.robot_radius_m, c.wall_N_per_m2, mu, 1)
    delta = 1e-5
    p = np.array([[2e-3 - D / 2 + delta], [0.0], [0.05]])  # pressed into the wall at +x
    ell = np.array([1e-3])
    v = np.array([[0.0], [0.0], [1e-3]])  # sliding along +z
    dt = 1e-3
    F = wf.forces(p, v, ell, 0, dt)
    fn = ell[0] * (c.wall_N_per_m2 * (delta - 0.5e-6))
    assert F[0, 0] == pytest.approx(-fn, rel=1e-9)  # the chain's wall law, pushing inward
    assert F[2, 0] == pytest.approx(-c.wall_N_per_m2 * ell[0] * 1e-6, rel=1e-9)  # stick: k_t ell u, u = 1 um
    for _ in range(100):  # on by 0.1 mm: far beyond the stick range mu delta
        F = wf.forces(p, v, ell, 0, dt)
    assert F[2, 0] == pytest.approx(-mu * fn, rel=1e-9)


def test_rod_and_chain_agree_on_a_designed_insertion():
    """Follow-the-leader-style rows of a 2-link robot with mixed magnetization in a turning
    field, at 1 mm stations: the chain converges like 1/S (docs/findings.md, elastica), so
    its continuum limit is extrapolated from S = 20 and 40 (Richardson, 2 c40 - c20); the
    rod at 10 elements per link is within 0.05 mm of it, and closer than the chain at 10
    segments per link is (the brief's goal on the ducts is 0.5 mm)."""
    des = design(2, 10e-3, moment_dir=(1.0, 0.0, 1.0))
    des = ChainDesign(des.link_length_m, des.joint_stiffness,
                      des.moments_body_Am2 * np.array([[1, 1, 1], [-1, 1, 1]]))
    sched = [(1e-3 * i, np.array([6e-3 * min(i, 10) / 10, 0.0, -3e-3 * max(0, i - 10) / 10])) for i in range(1, 21)]
    rod, _ = replay_rod(RodDesign(des, D, RHO), sched, 10)
    c10, c20, c40 = (replay(des, sched, S) for S in (10, 20, 40))
    worst_rod = worst_chain = 0.0
    for fr, f10, f20, f40 in zip(rod.frames, c10.frames, c20.frames, c40.frames):
        assert fr.stable and f40.stable
        limit = 2 * f40.points_m[::4] - f20.points_m[::2]
        worst_rod = max(worst_rod, np.max(np.linalg.norm(fr.points_m - limit, axis=1)))
        worst_chain = max(worst_chain, np.max(np.linalg.norm(f10.points_m - limit, axis=1)))
    assert worst_rod < 0.05e-3 and worst_rod < worst_chain, (worst_rod, worst_chain)
