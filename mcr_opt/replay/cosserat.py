"""A second judge: the schedule replayed in a Cosserat rod (PyElastica), docs/cosserat.md.

The robot is one PyElastica ``CosseratRod`` of ``n_links * S`` elements (S =
``--segments-per-link``, 1 mm elements by default) that lies, at the start, wholly inside a
straight sleeve behind the insertion point. A row of the schedule is executed as the rig
does it: the field is ramped to the row's value, then the sleeve pushes the rod out to
the row's insertion at a constant speed, then the rod relaxes until it is at rest
(:meth:`CosseratReplayer._relax`). The sleeve is a moving boundary condition
(:class:`SleeveBC`): every node behind the insertion point is held on the base axis and
every element whose proximal node is behind it keeps the base frame's directors, so the
rod is clamped straight at the insertion point and slides out of it.

Loads, all in the world (= coil) frame:
- the magnetic couple ``m x B`` on every element, with ``m`` the element's share of its
  link's moment (``magnetization_Am2`` / S), fixed in the element's material frame (the
  rod's directors d1, d2, d3 start as the base frame's x, y, z, the chain's body frame);
- the net weight per unit length ``(rho_robot - rho_fluid) A g`` of the solution's
  environment, lumped on the nodes by their Voronoi lengths;
- the lumen's wall and its Coulomb friction (:mod:`mcr_opt.replay.wall_friction`).

Stiffness from the solution's joint stiffness (paper Eq. 3, ``k = (Ex Ix, Ey Iy, Ez Iz) / l``):
the bend/twist matrix is ``diag(kx l, ky l, kz l)`` per element (bending from Ex, Ey,
torsion from Ez); shear ``27/28 G A`` (PyElastica's Timoshenko factor) with
``G = Ex / 3`` (an incompressible elastomer), stretch ``Ex A``. The masses only shape the
path to rest, not where it ends: the translational mass is the robot's, the rotational
inertia of torsion is raised so that the explicit step is set by stretching, not by the
stiff pseudo-modulus Ez (docs/cosserat.md, "Time step").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..rig_conditions import NOMINAL, RigCondition
from .chain import ChainDesign, Frame, ReplayResult, _Chain, path_errors
from .wall_friction import WallFriction

SHEAR_FACTOR = 27.0 / 28.0  # PyElastica's Timoshenko coefficient for a round section (Kaneko 1975)
POISSON = 0.5  # the elastomer is incompressible: G = E / 3
CFL = 0.35  # time step as a fraction of 2 / omega_max (the element's fastest mode)
DAMPING_RATIO = 1.0  # damping c = 2 * ratio * omega_1 of the free length's first bending mode
REST_TOL_M = 1e-7  # at rest: every node's velocity / decay rate < this [m] (what it has left to go)
RAMP_PERIODS = 1.0  # field ramp and push each take this many 1 / omega_1
MAX_RELAX_PERIODS = 60.0  # relaxation budget per row, in 1 / omega_1 (else: not converged)
CHECK_EVERY = 100  # steps between two rest checks


@dataclass(frozen=True)
class RodSettings:
    """The numerical settings of the relaxation (docs/cosserat.md); halving any of them
    must not move the answer (benchmarks/cosserat_vs_chain.py measures it)."""

    cfl: float = CFL
    damping_ratio: float = DAMPING_RATIO
    rest_tol_m: float = REST_TOL_M
    ramp_periods: float = RAMP_PERIODS
    max_relax_periods: float = MAX_RELAX_PERIODS

    def to_json(self) -> dict:
        return {"cfl": self.cfl, "damping_ratio": self.damping_ratio, "rest_tol_m": self.rest_tol_m,
                "ramp_periods": self.ramp_periods, "max_relax_periods": self.max_relax_periods}


@dataclass(frozen=True)
class RodDesign:
    """What the rod needs beyond the chain's :class:`ChainDesign`: the section and density."""

    chain: ChainDesign
    diameter_m: float
    density_kg_per_m3: float


def _elastica():
    """PyElastica's pieces (imported on use: the chain replay never pays for numba)."""
    import elastica as ea

    class Simulator(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
        pass

    return ea, Simulator


def rotation_xyz(q) -> np.ndarray:
    """``Rx(qx) Ry(qy) Rz(qz)``: the chain's joint rotation (docs/conventions.md)."""
    cx, sx, cy, sy, cz, sz = (math.cos(q[0]), math.sin(q[0]), math.cos(q[1]), math.sin(q[1]),
                              math.cos(q[2]), math.sin(q[2]))
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rx @ ry @ rz


class RodState:
    """What the loads and the sleeve read while the rod is stepped: the applied field,
    the insertion and its rate, updated by :class:`CosseratReplayer` between steps."""

    def __init__(self, origin, R0, total_length_m):
        self.origin, self.R0, self.length = np.asarray(origin, float), np.asarray(R0, float), float(total_length_m)
        self.field_T = np.zeros(3)
        self.insertion_m = 0.0
        self.rate_m_per_s = 0.0

    def first_free(self, dl: float) -> int:
        """The first node out of the sleeve (at z > 0; node i is at z = i dl - (L - s))."""
        return int(math.floor((self.length - self.insertion_m) / dl + 1e-9)) + 1


def _kernels():
    """The per-step pieces of the sleeve and the loads as numba kernels (compiled once,
    cached on disk): numpy's small-array overhead would otherwise cost more than the
    rod's own PyElastica kernels (docs/cosserat.md, "Where the time goes")."""
    global _KERNELS
    if _KERNELS is None:
        from numba import njit

        @njit(cache=True)
        def sleeve_values(pos, dirs, origin, axis, Q0, z0, dl):
            # nodes behind the insertion point on the base axis; directors of elements
            # that start behind it at the base frame; returns the number held of each
            eps = 1e-9 * dl
            n_nodes = pos.shape[1]
            held_nodes = 0
            held_elems = 0
            for i in range(n_nodes):
                z = i * dl + z0
                if z <= eps:
                    for a in range(3):
                        pos[a, i] = origin[a] + axis[a] * z
                    held_nodes += 1
                if i < n_nodes - 1 and z < -eps:
                    for a in range(3):
                        for b in range(3):
                            dirs[a, b, i] = Q0[a, b]
                    held_elems += 1
            return held_nodes, held_elems

        @njit(cache=True)
        def sleeve_rates(vel, omega, axis, rate, z0, dl):
            eps = 1e-9 * dl
            n_nodes = vel.shape[1]
            for i in range(n_nodes):
                z = i * dl + z0
                if z <= eps:
                    for a in range(3):
                        vel[a, i] = rate * axis[a]
                if i < n_nodes - 1 and z < -eps:
                    for a in range(3):
                        omega[a, i] = 0.0

        @njit(cache=True)
        def magnetic_torque(dirs, m, B, out):
            # PyElastica's torques are in the material frame: m_local x (Q B_world)
            for k in range(dirs.shape[2]):
                b0 = dirs[0, 0, k] * B[0] + dirs[0, 1, k] * B[1] + dirs[0, 2, k] * B[2]
                b1 = dirs[1, 0, k] * B[0] + dirs[1, 1, k] * B[1] + dirs[1, 2, k] * B[2]
                b2 = dirs[2, 0, k] * B[0] + dirs[2, 1, k] * B[1] + dirs[2, 2, k] * B[2]
                out[0, k] += m[1, k] * b2 - m[2, k] * b1
                out[1, k] += m[2, k] * b0 - m[0, k] * b2
                out[2, k] += m[0, k] * b1 - m[1, k] * b0

        _KERNELS = (sleeve_values, sleeve_rates, magnetic_torque)
    return _KERNELS


_KERNELS = None


def _sleeve_classes(ea):
    sleeve_values, sleeve_rates, magnetic_torque = _kernels()

    class SleeveBC(ea.ConstraintBase):
        """The straight sleeve the rod slides out of: nodes behind the insertion point on
        the base axis moving with the push; directors of elements that start behind it
        held at the base frame (the rod is clamped at the insertion point). An element
        leaving the sleeve gets the rig's starting imperfection (:meth:`_Chain.imperfection`)
        as a turn of its directors, once."""

        def __init__(self, state: RodState, dl: float, imperfection, **kwargs):
            super().__init__(**kwargs)
            self.state, self.dl = state, float(dl)
            self.imperfection = imperfection  # j -> (qx, qy, qz), or None
            self.Q0 = np.ascontiguousarray(state.R0.T)
            self.axis = np.ascontiguousarray(state.R0[:, 2])
            self.released = 0  # elements released from the sleeve so far (from the distal end)

        def constrain_values(self, system, time):
            z0 = -(self.state.length - self.state.insertion_m)
            _, held_elems = sleeve_values(system.position_collection, system.director_collection,
                                          self.state.origin, self.axis, self.Q0, z0, self.dl)
            n_out = system.n_elems - held_elems
            while self.released < n_out:
                j = system.n_elems - 1 - self.released  # the element now leaving
                if self.imperfection is not None:
                    turn = rotation_xyz(self.imperfection(self.released))
                    system.director_collection[:, :, j] = turn.T @ self.Q0
                self.released += 1

        def constrain_rates(self, system, time):
            z0 = -(self.state.length - self.state.insertion_m)
            sleeve_rates(system.velocity_collection, system.omega_collection, self.axis,
                         self.state.rate_m_per_s, z0, self.dl)

    class RodLoads(ea.NoForces):
        """Magnetic couples, net weight, and the wall with its friction."""

        def __init__(self, state: RodState, moments_local, weight_N_per_m, wall: WallFriction | None, dt):
            super().__init__()
            self.state = state
            self.m = np.ascontiguousarray(moments_local, dtype=float)  # (3, n_elems) material frame
            self.w = np.asarray(weight_N_per_m, float)
            self.wall, self.dt = wall, float(dt)
            self.node_length = None

        def apply_forces(self, system, time=0.0):
            if self.node_length is None:  # the nodes' Voronoi lengths, and their weight
                rl = system.rest_lengths
                self.node_length = np.concatenate(([0.5 * rl[0]], 0.5 * (rl[1:] + rl[:-1]), [0.5 * rl[-1]]))
                self.weight = np.outer(self.w, self.node_length) if np.any(self.w) else None
            if self.weight is not None:
                system.external_forces += self.weight
            if self.wall is not None:
                first = self.state.first_free(system.rest_lengths[0])
                F = self.wall.forces(system.position_collection, system.velocity_collection, self.node_length,
                                     first, self.dt)
                if F is not None:
                    system.external_forces += F

        def apply_torques(self, system, time=0.0):
            magnetic_torque(system.director_collection, self.m, self.state.field_T, system.external_torques)

    return SleeveBC, RodLoads


class CosseratReplayer:
    """The rod, one schedule row at a time (:meth:`row`), like :class:`~mcr_opt.replay.chain.Replayer`."""

    def __init__(self, rod: RodDesign, segments_per_link: int = 10, condition: RigCondition | None = None,
                 contact=None, friction: float = 0.0, perturbation_rad: float = 0.0,
                 settings: RodSettings = RodSettings()):
        ea, Simulator = _elastica()
        SleeveBC, RodLoads = _sleeve_classes(ea)
        design, self.condition = (condition or NOMINAL).placed(rod.chain)
        self.design, self.settings, self.S = design, settings, int(segments_per_link)
        scale = self.condition.stiffness_scale
        # the robot's elements, plus one stub that never leaves the sleeve: it clamps the
        # base at full insertion as the sleeve's last element does before
        n_el = design.n_links * self.S + 1
        self.dl = design.link_length_m / self.S
        L = design.n_links * design.link_length_m + self.dl
        d, rho = rod.diameter_m, rod.density_kg_per_m3
        A = math.pi * d**2 / 4
        R0 = np.asarray(design.base_rotation, float)
        origin = np.asarray(design.base_origin_m, float)
        self.state = RodState(origin, R0, L)
        link_of = np.maximum(np.arange(n_el) - 1, 0) // self.S
        EI = design.joint_stiffness[link_of] * design.link_length_m * scale  # (n_el, 3): Ex Ix, Ey Iy, Ez Iz
        Ex = float(np.mean(EI[:, 0])) / (math.pi * d**4 / 64)
        G = Ex / (2 * (1 + POISSON))
        start = origin - L * R0[:, 2]  # the rod's proximal end, deep in the sleeve
        # (copies: PyElastica normalises its direction arguments in place)
        self.rod = ea.CosseratRod.straight_rod(n_el, start, R0[:, 2].copy(), R0[:, 0].copy(), L, d / 2, rho,
                                               youngs_modulus=Ex, shear_modulus=G)
        r = self.rod
        for i in range(n_el):
            r.shear_matrix[:, :, i] = np.diag([SHEAR_FACTOR * G * A, SHEAR_FACTOR * G * A, Ex * A])
        # the Voronoi bend matrix: PyElastica averages neighbouring elements' by length
        EI_v = 0.5 * (EI[1:] + EI[:-1])
        for i in range(n_el - 1):
            r.bend_matrix[:, :, i] = np.diag(EI_v[i])
        # time step: the fastest element mode (stretch, shear, bending rotation) of explicit Verlet
        mu = rho * A
        I = math.pi * d**4 / 64
        omega_sq = max(4 * Ex * A / (mu * self.dl**2),
                       4 * SHEAR_FACTOR * G * A / (mu * self.dl**2) + 4 * SHEAR_FACTOR * G * A / (rho * I),
                       4 * float(np.max(EI[:, :2])) / (rho * I * self.dl**2))
        # torsion: its rotational inertia raised to put its mode at the same frequency
        J3 = float(np.max(EI[:, 2])) * 4 / (self.dl**2 * omega_sq)  # per unit length
        for i in range(n_el):
            r.mass_second_moment_of_inertia[2, 2, i] = max(r.mass_second_moment_of_inertia[2, 2, i], J3 * self.dl)
            r.inv_mass_second_moment_of_inertia[2, 2, i] = 1.0 / r.mass_second_moment_of_inertia[2, 2, i]
        self.omega_max = math.sqrt(omega_sq)
        self.dt = settings.cfl * 2.0 / self.omega_max
        self.EI_bend = float(np.mean(EI[:, :2]))
        self.mu = mu
        # the field and the rig's coil errors
        self._A = self.condition.field_matrix
        self._offset = np.asarray(self.condition.field_offset_T, float)
        m_el = design.moments_body_Am2[link_of] / self.S  # body frame = material frame of the straight rod
        m_el[0] = 0.0  # the stub is not the robot's
        chain = _Chain(design, self.S)
        chain.perturbation_rad = float(perturbation_rad)
        chain.random_imperfection_rad = float(self.condition.imperfection_rad)
        if chain.random_imperfection_rad:
            chain.rng = np.random.default_rng(self.condition.imperfection_seed)
        imperfect = chain.imperfection if (perturbation_rad or chain.random_imperfection_rad) else None
        self.wall = None
        self.contact = contact
        if contact is not None and contact.wall_N_per_m2 is not None:
            self.wall = WallFriction(contact.tube, contact.robot_radius_m, contact.wall_N_per_m2, friction, n_el + 1)
        sim = Simulator()
        sim.append(r)
        sim.constrain(r).using(SleeveBC, state=self.state, dl=self.dl, imperfection=imperfect)
        sim.add_forcing_to(r).using(RodLoads, state=self.state, moments_local=m_el.T,
                                    weight_N_per_m=np.asarray(design.weight_N_per_m, float), wall=self.wall,
                                    dt=self.dt)
        self._damping = {"c": 0.0}
        damping = self._damping

        state = self.state

        class RowDamper(ea.DamperBase):
            """Uniform linear damping, applied analytically (``exp(-c dt)``, PyElastica's
            uniform protocol), with ``c`` set per row from the free length
            (:meth:`CosseratReplayer._set_damping`). While the sleeve pushes at rate s',
            the nodes' velocity is damped relative to ``s' t`` (t the rod's tangent): a rod
            sliding along itself is not dragged by the damper, so the damper does not
            load the wall's friction during a push."""

            def dampen_rates(self, system, time):
                f = math.exp(-damping["c"] * damping["dt"])
                rate = state.rate_m_per_s
                if rate:
                    t = system.tangents
                    nt = np.concatenate((t[:, :1], t[:, 1:] + t[:, :-1], t[:, -1:]), axis=1)
                    ref = rate * nt / np.linalg.norm(nt, axis=0)
                    system.velocity_collection[:] = ref + (system.velocity_collection - ref) * f
                else:
                    system.velocity_collection *= f
                system.omega_collection *= f

        damping["dt"] = self.dt
        sim.dampen(r).using(RowDamper)
        sim.finalize()
        self.sim = sim
        self.stepper = ea.PositionVerlet()
        self.time = 0.0
        self.steps = 0
        self.steps_by_phase = {"field": 0, "push": 0, "relax": 0}
        self.B_prev = self._applied(np.zeros(3))
        self.state.field_T = self.B_prev.copy()
        self._clamp = None  # the Voronoi node whose bending stiffness is doubled (the clamp), and its own

    # ------------------------------------------------------------------ driving
    def _applied(self, B_commanded):
        return self._A @ np.asarray(B_commanded, float) + self._offset

    def _omega1(self, free_length: float) -> float:
        """First bending frequency of a clamped-free rod of this free length [rad/s]."""
        Lf = max(free_length, 2 * self.dl)
        return 1.875104**2 * math.sqrt(self.EI_bend / self.mu) / Lf**2

    def _run(self, duration: float, phase: str = "relax"):
        n = max(1, int(math.ceil(duration / self.dt)))
        for _ in range(n):
            self.time = self.stepper.step(self.sim, self.time, self.dt)
        self.steps += n
        self.steps_by_phase[phase] += n

    def _free_nodes(self):
        free = np.zeros(self.rod.n_elems + 1, dtype=bool)
        free[self.state.first_free(self.dl):] = True
        return free

    def _relax(self, omega1: float) -> bool:
        """Step until the rod is at rest: every free node's velocity, and every free
        element's angular velocity times its length, over the decay rate ``c / 2`` below
        ``rest_tol_m``. False when the budget runs out first."""
        rate = 0.5 * self._damping["c"]
        budget = self.settings.max_relax_periods / omega1
        t0 = self.time
        while self.time - t0 < budget:
            self._run(CHECK_EVERY * self.dt)
            free = self._free_nodes()
            v = np.max(np.linalg.norm(self.rod.velocity_collection[:, free], axis=0), initial=0.0)
            w = np.max(np.linalg.norm(self.rod.omega_collection[:, free[1:]], axis=0), initial=0.0) * self.dl
            if max(v, w) / rate < self.settings.rest_tol_m:
                return True
        return False

    def _set_damping(self, free_length):
        omega1 = self._omega1(free_length)
        self._damping["c"] = 2.0 * self.settings.damping_ratio * omega1
        return omega1

    def _ramp_field(self, B_world, omega1):
        B0 = self.B_prev
        if np.max(np.abs(B_world - B0)) == 0:
            return
        T = self.settings.ramp_periods / omega1
        n = max(1, int(math.ceil(T / (CHECK_EVERY * self.dt))))
        for j in range(1, n + 1):
            self.state.field_T = B0 + (B_world - B0) * j / n
            self._run(CHECK_EVERY * self.dt, "field")
        self.state.field_T = B_world.copy()

    def _push(self, target, omega1):
        s0 = self.state.insertion_m
        if abs(target - s0) < 1e-12:
            return
        T = self.settings.ramp_periods / omega1
        n = max(1, int(math.ceil(T / self.dt)))
        self.state.rate_m_per_s = (target - s0) / (n * self.dt)
        for j in range(1, n + 1):
            self.state.insertion_m = s0 + (target - s0) * j / n
            self.time = self.stepper.step(self.sim, self.time, self.dt)
        self.steps += n
        self.steps_by_phase["push"] += n
        self.state.rate_m_per_s = 0.0
        self.state.insertion_m = float(target)
        self.rod.velocity_collection[:, ~self._free_nodes()] = 0.0

    def row(self, insertion_m: float, field_T) -> Frame:
        """One schedule row in the rig's order (field, then advance; reversed under
        ``advance_first``), then the relaxation to rest."""
        B_cmd = np.asarray(field_T, float)
        B_world = self._applied(B_cmd)
        target = float(insertion_m)
        omega1 = self._set_damping(max(target, self.state.insertion_m))
        if self.condition.advance_first:
            self._push(target, omega1)
            self._ramp_field(B_world, omega1)
        else:
            self._ramp_field(B_world, omega1)
            self._push(target, omega1)
        self.B_prev = B_world
        self._clamp_at_exit()
        rested = self._relax(omega1)
        return self._frame(B_cmd, rested)

    def _clamp_at_exit(self):
        """Give the node at the insertion point a half Voronoi length of bending (twice the
        stiffness): the clamp is at that node, not at the held element's midpoint half an
        element behind it, so the free rod bends over its true length (docs/cosserat.md,
        "The clamp"; without it the tip angle is O(dl / L) too large)."""
        node = int(round((self.state.length - self.state.insertion_m) / self.dl))
        v = node - 1  # Voronoi index of that node (between elements node - 1 and node)
        if self._clamp is not None:
            self.rod.bend_matrix[:, :, self._clamp] = self._clamp_matrix
            self._clamp = None
        if 0 <= v < self.rod.n_elems - 1:
            self._clamp, self._clamp_matrix = v, self.rod.bend_matrix[:, :, v].copy()
            self.rod.bend_matrix[:, :, v] = 2.0 * self._clamp_matrix

    def _frame(self, B_cmd, rested) -> Frame:
        free = self._free_nodes()
        first = int(np.argmax(free)) - 1 if np.any(free) else self.rod.n_elems  # the node at the insertion point
        pts = self.rod.position_collection[:, first:].T.copy()
        pts[0] = self.state.origin  # held there (to round-off)
        frame = Frame(self.state.insertion_m, B_cmd.copy(), None, pts, None, bool(rested), bool(rested))
        if self.contact is not None:
            from .contact import frame_contact

            lengths = np.full(len(pts) - 1, self.dl)
            clearance, force = frame_contact(pts, lengths, self.contact.tube, self.contact.robot_radius_m,
                                             self.contact.wall_N_per_m2)
            if self.wall is not None:  # the friction's share of the wall's force
                ft = self.wall.tangential_magnitude()[first:]
                force = np.hypot(force, ft)
                frame.friction_mN = 1e3 * float(np.sum(ft))
            i = int(np.argmin(clearance))
            frame.clearance_mm = 1e3 * float(clearance[i])
            frame.clearance_at_mm = 1e3 * i * self.dl
            frame.contact_force_mN = 1e3 * float(np.sum(force))
            frame.contact_points = [int(j) for j in np.flatnonzero(clearance < 0.0)]
        frame.twist_deg = self._twist_deg(first)
        return frame

    def _twist_deg(self, first: int) -> float:
        """Largest accumulated twist along the free rod (the integral of kappa_3), deg:
        the rod's counterpart of the chain's summed qz."""
        k3 = self.rod.kappa[2, first:] * self.rod.rest_voronoi_lengths[first:]
        return float(np.degrees(np.max(np.abs(np.cumsum(k3)), initial=0.0)))


def replay_rod(rod: RodDesign, schedule, segments_per_link: int = 10, path_points_m=None,
               condition: RigCondition | None = None, contact=None, friction: float = 0.0,
               perturbation_rad: float = 0.0, settings: RodSettings = RodSettings()):
    """Replay ``schedule`` in the rod: a :class:`ReplayResult` (frames without joint
    angles or Hessian) and the run's statistics (steps, time step, wall-clock)."""
    import time as _time

    t0 = _time.perf_counter()
    robot = CosseratReplayer(rod, segments_per_link, condition, contact, friction, perturbation_rad, settings)
    t_build = _time.perf_counter() - t0
    frames = [robot.row(s, B) for s, B in schedule]
    step_err, mean_err = path_errors(frames, robot.design, robot.S, path_points_m)
    result = ReplayResult(robot.S, frames, step_err, mean_err, max((f.twist_deg for f in frames), default=0.0),
                          all(f.stable for f in frames), all(f.converged for f in frames), contact is not None)
    stats = {"steps": robot.steps, "steps_by_phase": robot.steps_by_phase, "time_step_s": robot.dt, "simulated_time_s": robot.time,
             "build_s": t_build, "wall_clock_s": _time.perf_counter() - t0, "friction": friction,
             "settings": settings.to_json()}
    return result, stats
