"""Quasi-static replay of an insertion schedule by continuation (docs/conventions.md).

Each link is split into S equal segments (moment m/S each, joint stiffness S*k). The free
chain is the distal part of the robot that is out of the sleeve, listed base first; what
is inside is straight and clamped, so the free chain's base frame is the robot's base
frame. At each schedule row the rig first sets the new field, then advances: the replay
does the same, ramping the field in small sub-steps and letting segments emerge one at a
time (a new segment appears straight, q = 0, and the rest keep their angles), and after
every sub-step it descends to the nearest energy minimum from the previous state with a
damped, Hessian-modified Newton method. An insertion that is not a whole number of
segments leaves a partial segment at the base (length f*l/S, moment f*m/S, stiffness
S*k/f), so any increment works.

The gradient and Hessian are the analytic ones of :mod:`mcr_opt.model`. The Hessian is
used in its semiseparable form (:mod:`mcr_opt.replay.semiseparable`): its generators
and an O(n) LDL^T factorisation, solve and smallest eigenvalue, computed by a small C
kernel built on first use, so a Newton step costs O(n) and a replay about rows x joints;
where no C compiler is at hand, the dense numpy/LAPACK path (:mod:`mcr_opt.replay.lapack`,
O(n^3) per step) gives the same equilibria (docs/replay.md).

Gravity and buoyancy (docs/conventions.md, "Gravity"): a design with a nonzero
``weight_N_per_m`` (the robot's weight minus buoyancy per unit length, world frame) adds
the potential of that load on every rigid segment (at its midpoint, exact for a rigid
segment) to the energy; the kernel's generators then have rank 5, still O(n).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from dataclasses import replace as dc_replace

import numpy as np

from .. import model
from ..rig_conditions import NOMINAL, RigCondition
from .contact import ContactChain, LumenContact, frame_contact
from .kernel import load as load_kernel
from .lapack import DenseChain, DenseHessian
from .semiseparable import KernelChain

FIELD_SUBSTEP_T = 1e-3  # largest field change per continuation sub-step
# Largest field per axis a row may have. Coils make tens of mT; beyond 1 T a value is a
# unit slip or a corrupt input, and the replay would walk to it in FIELD_SUBSTEP_T steps
# (10^9 of them for 1e6 T), so it is refused instead.
MAX_FIELD_T = 1.0
GRAD_TOL = 1e-10  # |dU/dq|_inf / k_bar at convergence (dimensionless torque)
MAX_NEWTON = 200
STABLE_TOL = 1e-9  # min Hessian eigenvalue / k_bar above which a frame counts as stable
SADDLE_ESCAPES = 5
SADDLE_PUSH_RAD = 1e-3  # size of the push off a saddle (norm of the joint-angle change)


@dataclass(frozen=True)
class ChainDesign:
    """What the replay needs to know of a designed robot (base frame, SI units)."""

    link_length_m: float
    joint_stiffness: np.ndarray  # (N, 3) per link, for the link-level chain
    moments_body_Am2: np.ndarray  # (N, 3) per link, body frame
    base_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))  # world <- base
    base_origin_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # weight minus buoyancy per unit length, world frame [N/m] (mcr_opt.environment); zero: left out
    weight_N_per_m: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def n_links(self) -> int:
        return len(self.moments_body_Am2)

    @property
    def k_bar(self) -> float:
        """Mean bending joint stiffness of the design links (the eigenvalue scale)."""
        return float(np.mean(self.joint_stiffness[:, :2]))

    @property
    def bending_EI_Nm2(self) -> float:
        """The links' mean bending stiffness E I [N m^2] (k_bar times the link length)."""
        return self.k_bar * self.link_length_m


def design_from_solution(sol):
    """``(ChainDesign, schedule, path_points_world)`` of a loaded solution file
    (:class:`mcr_opt.solution.LoadedSolution`): what every replay of a solution needs
    (the path is None when the file has none)."""
    design = ChainDesign(sol.link_length_m, sol.joint_stiffness, sol.moments_body_Am2,
                         sol.base_rotation, sol.base_origin_m, sol.weight_N_per_m)
    return design, sol.schedule, sol.path_points_m


@dataclass
class Frame:
    insertion_m: float
    field_T: np.ndarray
    joint_angles_rad: np.ndarray | None  # (n_free, 3) base first; None for the rod (mcr_opt.replay.cosserat)
    points_m: np.ndarray  # (n_free + 1, 3) world
    min_hessian_eig: float | None  # None for the rod
    stable: bool
    converged: bool
    # with a lumen (docs/replay.md, "Lumen and contact"); None / 0 without one
    clearance_mm: float | None = None  # smallest over the robot's points
    clearance_at_mm: float | None = None  # where: arc length along the robot from the insertion point
    contact_force_mN: float = 0.0  # the wall's total force on the robot
    contact_points: list = field(default_factory=list)  # indices into points_m beyond the wall
    twist_deg: float | None = None  # the rod's largest accumulated twist (the chain's is from its angles)
    friction_mN: float | None = None  # the rod's: the wall's total friction force (None: no friction modelled)


@dataclass
class ReplayResult:
    segments_per_link: int
    frames: list[Frame]
    step_mean_error_mm: list[float]
    mean_spatial_error_mm: float
    max_twist_deg: float
    stable_throughout: bool
    all_converged: bool
    has_lumen: bool = False

    def to_json(self) -> dict:
        # arrays as lists here: the JSON writer's per-object fallback costs more than tolist
        return {
            "format": "mcr-opt/simulation", "version": 1,
            "segments_per_link": self.segments_per_link,
            "frames": [{
                "insertion_m": f.insertion_m, "field_T": f.field_T.tolist(),
                "joint_angles_rad": None if f.joint_angles_rad is None else f.joint_angles_rad.tolist(),
                "points_m": f.points_m.tolist(),
                "min_hessian_eig": f.min_hessian_eig, "stable": f.stable,
                "converged": f.converged, "clearance_mm": f.clearance_mm,
                "clearance_at_mm": f.clearance_at_mm, "contact_force_mN": f.contact_force_mN,
                "contact_points": f.contact_points,
                **({} if f.friction_mN is None else {"friction_mN": f.friction_mN}),
            } for f in self.frames],
            "metrics": self.metrics(),
        }

    def metrics(self) -> dict:
        return {"mean_spatial_error_mm": self.mean_spatial_error_mm,
                "step_mean_error_mm": self.step_mean_error_mm,
                "max_twist_deg": self.max_twist_deg,
                "stable_throughout": self.stable_throughout,
                "all_converged": self.all_converged, **self.contact_metrics()}

    def contact_metrics(self) -> dict:
        """``min_clearance_mm`` (None without a lumen), where it is, ``contact_free`` and
        ``max_contact_force_mN`` over all frames (docs/file-formats.md)."""
        if not self.has_lumen:
            return {"min_clearance_mm": None, "contact_free": True, "max_contact_force_mN": 0.0}
        frames = [f for f in self.frames if f.clearance_mm is not None]
        worst = min(frames, key=lambda f: f.clearance_mm)
        return {"min_clearance_mm": worst.clearance_mm,
                "min_clearance_at": {"insertion_mm": 1e3 * worst.insertion_m, "robot_arc_mm": worst.clearance_at_mm},
                "contact_free": bool(worst.clearance_mm >= 0.0),
                "max_contact_force_mN": max(f.contact_force_mN for f in frames)}


class _Chain:
    """The free part of the segmented robot: joint angles base first, base fraction f."""

    def __init__(self, design: ChainDesign, segments_per_link: int):
        self.S = segments_per_link
        self.n_total = design.n_links * self.S
        self.seg_len = design.link_length_m / self.S
        link_of = np.arange(self.n_total) // self.S
        self.k_seg = design.joint_stiffness[link_of] * self.S
        self.m_seg = design.moments_body_Am2[link_of] / self.S
        self.q = np.zeros((0, 3))
        self.f = 1.0  # fraction of the base segment that is out
        self.perturbation_rad = 0.0
        self.random_imperfection_rad = 0.0
        self.rng = None
        self._arrays_key = None  # (n_free, f) that self._arrays was built for
        self._gravity_key = None  # (n_free, f) that self._gravity_n was built for

    def imperfection(self, j) -> np.ndarray:
        """The starting angles of the j-th segment to emerge: zero, a small pattern that
        is deterministic and asymmetric in x and z (so a symmetric pitchfork cannot hide),
        plus, for an imperfect robot, seeded random angles on all three axes."""
        a = self.perturbation_rad
        q = a * np.array([np.sin(1.3 * j + 0.4), 0.0, np.cos(0.7 * j + 0.2)])
        if self.random_imperfection_rad:
            q = q + self.rng.normal(0.0, self.random_imperfection_rad, 3)
        return q

    @property
    def n_free(self) -> int:
        return len(self.q)

    @property
    def insertion(self) -> float:
        return 0.0 if self.n_free == 0 else (self.n_free - 1 + self.f) * self.seg_len

    def arrays(self):
        """(k, m, lengths) of the free segments, base first, partial base applied.

        Built once per chain state (they change only as segments emerge or retract);
        callers read them and never write to them.
        """
        key = (self.n_free, self.f)
        if key != self._arrays_key:
            idx = np.arange(self.n_total - self.n_free, self.n_total)
            k = self.k_seg[idx].copy()
            m = self.m_seg[idx].copy()
            lengths = np.full(self.n_free, self.seg_len)
            if self.n_free:
                k[0] /= self.f
                m[0] *= self.f
                lengths[0] *= self.f
            self._arrays, self._arrays_key = (k, m, lengths), key
        return self._arrays

    def gravity_moments(self) -> np.ndarray:
        """The free segments' gravity "moments" (model.gravity_moments of their lengths),
        built once per chain state like :meth:`arrays`."""
        key = (self.n_free, self.f)
        if key != self._gravity_key:
            self._gravity_n = model.gravity_moments(self.arrays()[2])
            self._gravity_key = key
        return self._gravity_n

    def pieces_to(self, target: float):
        """Yield after each emergence/retraction piece on the way to ``target`` [m]."""
        eps = 1e-9 * self.seg_len
        while abs(self.insertion - target) > eps:
            if target > self.insertion:
                if self.n_free and self.f < 1.0 - 1e-12:
                    self.f = min(1.0, self.f + (target - self.insertion) / self.seg_len)
                else:
                    if self.n_free >= self.n_total:
                        raise ValueError(f"insertion {target:.6g} m exceeds the robot's length")
                    remaining = target - self.insertion
                    # emerges straight (up to the optional imperfection)
                    self.q = np.vstack([self.imperfection(self.n_free)[None, :], self.q])
                    self.f = min(1.0, remaining / self.seg_len)
                    if self.f < 1e-6:  # too small to matter; avoids a near-rigid joint
                        self.q, self.f = self.q[1:], 1.0
                        return
            else:
                shrink = (self.insertion - target) / self.seg_len
                if shrink >= self.f - 1e-12:
                    self.q, self.f = self.q[1:], 1.0
                else:
                    self.f -= shrink
            yield


def new_evaluator():
    """The chain's energy and derivatives for one replay: the structured O(n) Hessian of
    the compiled kernel (:mod:`mcr_opt.replay.semiseparable`) where it can be had, else
    the dense numpy/LAPACK one (docs/replay.md); the same equilibria either way."""
    lib = load_kernel()
    return KernelChain(lib) if lib is not None else DenseChain()


_NO_HESSIAN = DenseHessian(np.zeros((0, 0)))  # the empty chain's


def equilibrium(q0, k, m, B, k_bar, max_iter=MAX_NEWTON, gravity=None):
    """Nearest *stable* energy minimum from q0 (see :func:`_descend`): (q, H, converged).

    A descent that ends on a saddle (it can, where symmetry zeroes the gradient along
    the unstable direction, e.g. out of plane for a planar design) is pushed off it along
    the unstable eigenvector and continued, as the real robot would fall off it. The push
    goes to the side the shape already leans to, so the result stays deterministic.
    ``gravity``: (n_body, w_base) of :mod:`mcr_opt.model`, or None.
    """
    q, hess, ok = _equilibrium(q0, k, m, B, k_bar, max_iter, gravity=gravity)
    return q, _mirror(hess.dense_lower()), ok


def _mirror(H_lower):
    """The full symmetric matrix from its lower triangle."""
    return np.where(model._lower_mask(len(H_lower)), H_lower, H_lower.T)


def _equilibrium(q0, k, m, B, k_bar, max_iter=MAX_NEWTON, ev=None, predictor=None, gravity=None):
    """:func:`equilibrium` returning (q, Hessian object at q, ok); ``ev`` the evaluator
    (:func:`new_evaluator`)."""
    ev = ev or new_evaluator()
    q, hess, ok = _descend(q0, k, m, B, k_bar, max_iter, ev, predictor, gravity)
    for _ in range(SADDLE_ESCAPES):
        if hess.ne == 0 or hess.positive_definite:
            break
        w, V = np.linalg.eigh(hess.dense_lower())  # reads the lower triangle
        if w[0] / k_bar > -STABLE_TOL:
            break
        v = V[:, 0]
        sign = 1.0 if float(v @ q.reshape(-1)) >= 0 else -1.0
        q, hess, ok = _descend(q + sign * SADDLE_PUSH_RAD * v.reshape(-1, 3), k, m, B, k_bar, max_iter, ev,
                               gravity=gravity)
    return q, hess, ok


def _descend(q0, k, m, B, k_bar, max_iter=MAX_NEWTON, ev=None, predictor=None, gravity=None):
    """Nearest energy minimum from q0: damped Newton with an eigenvalue-shifted Hessian.

    Returns (q, H, converged): H the Hessian at q (a :class:`StructuredHessian` or
    :class:`DenseHessian`, with its factor). Where the Hessian is positive definite (its
    factor's pivots are all positive) the step is the plain Newton step; elsewhere the
    eigenvalues are mirrored and floored so the step still descends, and an Armijo line
    search on U keeps the iterate on the branch it started from instead of jumping to a
    saddle or a far minimum. Every Hessian is factored once, as it is computed: the
    factor serves the next step and, at the last iterate, tells the caller whether the
    point is a minimum. ``ev`` evaluates energy and derivatives (:func:`new_evaluator`).

    ``predictor``: the (positive definite) Hessian at q0 for the previous field, where q0
    is the (stable) equilibrium of the previous field sub-step. The first step is then
    the continuation's tangent predictor, -H_prev^-1 g(q0, B): the Newton step but for the
    Hessian's change with the field, and it saves evaluating that Hessian at q0. It is
    kept only where it is safe to: it lowers the energy (the same Armijo test as the line
    search) and lands where the Hessian is positive definite; otherwise the descent starts
    from q0 as without it, and either way it goes on to the same minimum.
    ``gravity``: (n_body, w_base) of :mod:`mcr_opt.model` (passed to ``ev``), or None.
    """
    q = np.asarray(q0, dtype=float).reshape(-1, 3).copy()
    if q.size == 0:
        return q, _NO_HESSIAN, True
    ev = ev or new_evaluator()
    grav = () if gravity is None else (gravity,)
    floor = 1e-6 * k_bar
    started = False
    if predictor is not None and predictor.ne == q.size and predictor.positive_definite:
        U0, g0 = ev.gradient(q, k, m, B, *grav)
        if np.max(np.abs(g0)) / k_bar >= GRAD_TOL:
            step = -predictor.solve(g0)
            q_p = (q.reshape(-1) + step).reshape(-1, 3)
            U, g, H = ev.derivatives(q_p, k, m, B, *grav)
            if H.positive_definite and U <= U0 + 1e-4 * float(g0 @ step):
                q, started = q_p, True
    if not started:
        U, g, H = ev.derivatives(q, k, m, B, *grav)
    for _ in range(max_iter):
        if np.max(np.abs(g)) / k_bar < GRAD_TOL:
            return q, H, True
        if H.positive_definite:
            step = -H.solve(g)
        else:
            w, V = np.linalg.eigh(H.dense_lower())
            step = -(V @ ((V.T @ g) / np.maximum(np.abs(w), floor)))
        qf = q.reshape(-1)
        if (H.positive_definite and np.max(np.abs(step)) < 1e-3
                and not _touches_differently(ev, q, (qf + step).reshape(-1, 3))):
            # convex and close: the full Newton step; the energy test would only see
            # round-off here (U changes below its last digits). Not where the step
            # changes which points touch a lumen's wall: the Hessian does not see that
            # coming, and full steps into the wall and out again can cycle.
            q_try = (qf + step).reshape(-1, 3)
        else:
            slope = float(g @ step)
            t = 1.0
            for _ls in range(40):
                q_try = (qf + t * step).reshape(-1, 3)
                if ev.energy(q_try, k, m, B, *grav) <= U + 1e-4 * t * slope:
                    break
                t *= 0.5
            else:
                break  # no decrease possible: at the numerical floor
        q = q_try
        U, g, H = ev.derivatives(q, k, m, B, *grav)
    return q, H, bool(np.max(np.abs(g)) / k_bar < GRAD_TOL)


def _touches_differently(ev, q_a, q_b) -> bool:
    """Whether a lumen's wall (:class:`~mcr_opt.replay.contact.ContactChain`) touches
    other points at q_b than at q_a; False for an evaluator without a wall."""
    touching = getattr(ev, "touching", None)
    return touching is not None and touching(q_a) != touching(q_b)


class Replayer:
    """The quasi-static robot, one schedule row at a time (the replay and the rig-sim plant).

    ``row(insertion_m, field_T)`` executes one row as the rig does (docs/conventions.md: the field
    first, then the advance, unless the condition says otherwise) and returns its
    :class:`Frame`. See :func:`replay` for the arguments.
    """

    def __init__(self, design: ChainDesign, segments_per_link: int = 10, start_inserted_m: float = 0.0,
                 perturbation_rad: float = 0.0, condition: RigCondition | None = None,
                 contact: LumenContact | None = None):
        # a base pose moves the robot (the path and the tracker stay): applied here, once
        design, self.condition = (condition or NOMINAL).placed(design)
        self.k_bar = design.k_bar  # eigenvalues stay in units of the design's own k_bar
        if self.condition.stiffness_scale != 1.0:
            design = dc_replace(design, joint_stiffness=design.joint_stiffness * self.condition.stiffness_scale)
        self.design = design
        self.chain = _Chain(design, segments_per_link)
        self.R0 = np.asarray(design.base_rotation, dtype=float)
        self.origin = np.asarray(design.base_origin_m, dtype=float)
        # the load in the (placed) base frame; None where gravity is left out
        w_base = self.R0.T @ np.asarray(design.weight_N_per_m, dtype=float)
        self.weight_base = w_base if np.any(w_base) else None
        # condition.applied_field(B) = A @ B + offset, with A and offset taken once
        self._field_matrix = self.condition.field_matrix
        self._field_offset = np.asarray(self.condition.field_offset_T, dtype=float)
        self.B_prev = self._applied_field(np.zeros(3))
        self.chain.perturbation_rad = float(perturbation_rad)
        self.chain.random_imperfection_rad = float(self.condition.imperfection_rad)
        if self.chain.random_imperfection_rad:  # numpy.random is imported only for this
            self.chain.rng = np.random.default_rng(self.condition.imperfection_seed)
        for _ in self.chain.pieces_to(start_inserted_m):
            pass
        self._hess = _NO_HESSIAN  # the Hessian at the current state, with its factor
        self._eigvec = None  # the last frame's lowest eigenvector (a start for the next one)
        self._ev = new_evaluator()
        self.contact = contact
        if contact is not None and contact.wall_N_per_m2 is not None:
            # the lumen is fixed in the world: in the (placed) robot's base frame here
            self._ev = ContactChain(self._ev, contact.tube.in_frame(self.origin, self.R0), contact.robot_radius_m,
                                    contact.wall_N_per_m2, lambda: self.chain.arrays()[2])

    def _applied_field(self, B_commanded) -> np.ndarray:
        return self._field_matrix @ B_commanded + self._field_offset

    def _settle(self, B_base, field_step: bool = False) -> bool:
        """Descend to the equilibrium at B_base from the current state. ``field_step``: only
        the field changed since the last settle (same chain, same angles), so the last
        Hessian's factor serves as the continuation predictor."""
        k, m, _ = self.chain.arrays()
        self.chain.q, self._hess, ok = _equilibrium(
            self.chain.q, k, m, B_base, self.k_bar, ev=self._ev, predictor=self._hess if field_step else None,
            gravity=self.gravity())
        return ok

    def gravity(self):
        """(n_body, w_base) of the free chain's gravity term, or None without gravity."""
        if self.weight_base is None:
            return None
        return self.chain.gravity_moments(), self.weight_base

    def _min_eigenvalue(self) -> float:
        """The current Hessian's smallest eigenvalue, its search started from the last
        frame's eigenvector (joints emerge and retract at the base: the vector is padded
        or cut there). The start saves iterations only; the value is certified either way."""
        ne, start = self._hess.ne, self._eigvec
        if start is not None and len(start) != ne:
            start = np.concatenate((np.zeros(ne - len(start)), start)) if len(start) < ne else start[len(start) - ne:]
        lam, self._eigvec, _ = self._hess.min_eigenpair(start=start)
        return lam

    def withdraw(self, insertion_m: float, field_T) -> Frame:
        """One retraction row, in the rig's order: the field first, then the base withdraws
        to ``insertion_m`` (never further out than now). The withdrawn segments re-enter
        the straight, clamped sleeve one at a time (the free chain loses its base segment,
        the rest keep their joint angles), each followed by the equilibrium, as in
        :meth:`row` (docs/replay.md, "Retraction")."""
        if float(insertion_m) > self.chain.insertion + 1e-9 * self.chain.seg_len:
            raise ValueError(f"a retraction row goes out to {float(insertion_m):.6g} m, "
                             f"beyond the {self.chain.insertion:.6g} m inserted")
        return self.row(insertion_m, field_T)

    def snapshot(self):
        """The robot's state (free angles, base fraction, applied field): :meth:`restore`
        continues from it, as if the rows since had not been run."""
        return self.chain.q.copy(), self.chain.f, self.B_prev.copy()

    def restore(self, state) -> None:
        q, f, B = state
        self.chain.q, self.chain.f, self.B_prev = q.copy(), f, B.copy()
        self._hess, self._eigvec = _NO_HESSIAN, None

    def row(self, insertion_m: float, field_T) -> Frame:
        chain, R0 = self.chain, self.R0
        s_target = float(insertion_m)
        B_commanded = np.asarray(field_T, dtype=float)
        if not np.all(np.isfinite(B_commanded)):
            raise ValueError(f"field {B_commanded.tolist()} T is not finite (limit {MAX_FIELD_T:g} T per axis)")
        B_world = self._applied_field(B_commanded)
        if np.max(np.abs(B_world)) > MAX_FIELD_T:
            raise ValueError(f"field {B_world.tolist()} T (commanded {B_commanded.tolist()} T) is beyond "
                             f"{MAX_FIELD_T:g} T per axis")
        B_prev = self.B_prev
        converged = True
        if self.condition.advance_first:
            for _ in chain.pieces_to(s_target):
                converged &= self._settle(R0.T @ B_prev)
        n_sub = max(1, int(np.ceil(np.max(np.abs(B_world - B_prev)) / FIELD_SUBSTEP_T)))
        for j in range(1, n_sub + 1):
            converged &= self._settle(R0.T @ (B_prev + (B_world - B_prev) * j / n_sub), field_step=True)
        for _ in chain.pieces_to(s_target):
            converged &= self._settle(R0.T @ B_world)
        self.B_prev = B_world
        min_eig = self._min_eigenvalue() / self.k_bar if chain.n_free else np.inf
        _, _, lengths = chain.arrays()
        pts = (self.origin + self._ev.points(chain.q, lengths) @ R0.T
               if chain.n_free else self.origin[None, :].copy())
        frame = Frame(chain.insertion, B_commanded.copy(), chain.q.copy(), pts,
                      float(min_eig) if np.isfinite(min_eig) else 0.0,
                      bool(min_eig > STABLE_TOL), bool(converged))
        if self.contact is not None:
            self._measure_contact(frame, lengths if chain.n_free else np.zeros(0))
        return frame

    def _measure_contact(self, frame: Frame, lengths) -> None:
        """The frame's clearance, where it is smallest, and the wall's force."""
        c = self.contact
        clearance, force = frame_contact(frame.points_m, lengths, c.tube, c.robot_radius_m, c.wall_N_per_m2)
        i = int(np.argmin(clearance))
        arc = np.concatenate(([0.0], np.cumsum(lengths)))
        frame.clearance_mm = 1e3 * float(clearance[i])
        frame.clearance_at_mm = 1e3 * float(arc[i])
        frame.contact_force_mN = 1e3 * float(np.sum(force))
        frame.contact_points = [int(j) for j in np.flatnonzero(clearance < 0.0)]


def replay(design: ChainDesign, schedule, segments_per_link: int = 10,
           path_points_m=None, start_inserted_m: float = 0.0,
           perturbation_rad: float = 0.0, condition: RigCondition | None = None,
           contact: LumenContact | None = None) -> ReplayResult:
    """Replay ``schedule`` (rows of (insertion_m, field_T world)) by continuation.

    ``path_points_m`` (N+1, 3 world) enables the Fig. 8 error metrics. A robot that starts
    ``start_inserted_m`` out (straight, no field) serves the free-space ramp of paper
    Sec. II-D; ``perturbation_rad`` gives every segment a small asymmetric starting angle
    as it emerges (an imperfect robot), so that an instability hidden by symmetry shows.
    ``condition`` replays on a rig that is not the model (:mod:`mcr_opt.rig_conditions`): the
    coils make ``condition.applied_field`` of each row's field, the moduli are scaled,
    the row's two operations may come in the other order, and emerging segments may start
    at random angles. Frames keep the *commanded* field; eigenvalues stay in units of the
    design's own k_bar. ``contact`` (:func:`mcr_opt.replay.contact.lumen_contact`): the
    lumen the robot is in; every frame then reports its clearance, and with a wall law the
    wall pushes back where the robot would cross it (docs/replay.md).
    """
    robot = Replayer(design, segments_per_link, start_inserted_m, perturbation_rad, condition, contact)
    return run_rows(robot, schedule, path_points_m)


def run_rows(robot: Replayer, schedule, path_points_m=None, withdraw: bool = False) -> ReplayResult:
    """The rows of ``schedule`` on ``robot`` from its current state, and their metrics.
    ``withdraw``: retraction rows (:meth:`Replayer.withdraw`), e.g. after an insertion on
    the same robot (docs/replay.md, "Retraction")."""
    step = robot.withdraw if withdraw else robot.row
    frames = [step(row[0], row[1]) for row in schedule]
    S = robot.chain.S
    step_err, mean_err = path_errors(frames, robot.design, S, path_points_m)
    return ReplayResult(S, frames, step_err, mean_err, max_twist_deg(frames),
                        all(f.stable for f in frames if len(f.joint_angles_rad)),
                        all(f.converged for f in frames), robot.contact is not None)


def max_twist_deg(frames) -> float:
    """Largest accumulated twist (sum of qz from the base) anywhere, any frame [deg]."""
    worst = 0.0
    for f in frames:
        if len(f.joint_angles_rad):
            worst = max(worst, float(np.max(np.abs(np.cumsum(f.joint_angles_rad[:, 2])))))
    return float(np.degrees(worst))


def whole_link_frames(frames, link_length_m: float, n_links: int) -> dict[int, Frame]:
    """The last frame at each whole-link insertion t = 1..N (design step t)."""
    out = {}
    for f in frames:
        t = f.insertion_m / link_length_m
        if abs(t - round(t)) < 1e-6 and 1 <= round(t) <= n_links:
            out[int(round(t))] = f
    return out


def path_errors(frames, design: ChainDesign, S: int, path_points_m):
    """Per design step, the mean distance of link ends to path points 1..t [mm]."""
    if path_points_m is None:
        return [], float("nan")
    path = np.asarray(path_points_m, dtype=float)
    by_step = whole_link_frames(frames, design.link_length_m, design.n_links)
    errors = []
    for t in range(1, design.n_links + 1):
        if t not in by_step:
            continue
        link_ends = by_step[t].points_m[S::S][:t]
        errors.append(1e3 * float(np.mean(np.linalg.norm(link_ends - path[1:t + 1], axis=1))))
    return errors, (float(np.mean(errors)) if errors else float("nan"))
