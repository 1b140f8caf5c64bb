"""The analytic safe baseline: a CBF-QP safety filter, :class:`SafetyFilter`, and its wrapper
:class:`SafetyShield` (issue 20, item 4).

Each control period the filter replaces a nominal action a_nom (the paper's law,
:class:`~sar_gym.baselines.DecentralizedController`, or any policy) by the closest action that
keeps every clearance h (rod pairs and rods against obstacles, :mod:`sar_gym.geometry`) positive:

    a* = argmin_a ‖a − a_nom‖²   s.t.   |a_i| <= a_max,   ψ_2,c(a) >= 0 for every clearance c
    within the margin.

**Exponential CBF.** The inputs are forces, so h has relative degree 2 and the constraint is an
exponential control barrier function (Ames et al., *Control Barrier Functions: Theory and
Applications*, ECC 2019, arXiv:1903.11199, §III-B; Nguyen & Sreenath 2016):

    ψ_2 = ḧ + k_1 ḣ + k_0 h >= 0,   k_1 = p_1 + p_2,  k_0 = p_1 p_2   (``rates`` = (p_1, p_2)),

the poles of ḧ + k_1 ḣ + k_0 h = 0 at −p_1, −p_2, so that h >= 0 is forward invariant while
ψ_1 = ḣ + p_1 h >= 0 holds. With ∇h from :mod:`sar_gym.geometry`,

    ḣ = ⟨∇h, Q̇⟩,   ḧ = ⟨∇h, Q̈⟩ + Q̇ᵀ ∇²h Q̇,

and the curvature term Q̇ᵀ∇²hQ̇ is the central difference of ∇h along Q̇,
⟨∇h(Q + εQ̇) − ∇h(Q − εQ̇), Q̇⟩ / 2ε.

**Smooth features.** A rod pair's clearance (segment distance − 2r) is a min over the closest
features of the two rods, and it is not smooth where the closest points move from one feature
to another: there ḣ jumps down, and a CBF on the pair's clearance alone lets the rods into
contact (measured on SafeFold-v0 with no buffer: −2.5 mm in every episode). So each pair gives a
row per feature: each endpoint of one rod against the other rod (a point to a segment, C¹
outside it), and the pair's own clearance only where it is below all four (closest points
inside both rods: crossing rods in space). h >= 0 holds where every feature's does (a min of
barrier functions: Glotfelter, Cortés & Egerstedt, *Nonsmooth barrier functions with
applications to multi-robot systems*, IEEE L-CSS 2017). All of them, at Q and at Q ± εQ̇, come
from one :func:`sar_gym.geometry.clearance_gradients` call (an endpoint is a rod of zero length
there; see ``_Workspace._stack_tree``). Rod-obstacle clearances are geometry's
(:func:`~sar_gym.geometry.obstacle_gradients`): a rod to a sphere is C¹, the floor's min over a
rod's two endpoints keeps its kink.

**Q̈ is affine in the action**, and it comes from the one physics kernel, not a copy of it: the
env's force structure F = M(1 f_lᵀ/m_1 + G + HᵀU) (eq. (proposed_controller), the kernel's
``recursive_forces``) is affine in U, U is linear in the action (the kernel's ``edge_inputs``,
u_j = u_max a_j n̂_j), and Theorem 1's λ (eq. (Lambda)) is affine in F, so Q̈ (eq. (consensus),
the kernel's ``accelerations``) is affine in a. One batched kernel call at the current state for
the zero action and for each unit action gives Q̈(a) = Q̈_0 + Σ_i a_i (Q̈(e_i) − Q̈_0) exactly.
The model is the nominal one (the masses the force structure compensates, f_l(t) fed forward
exactly): under ``mass_range`` or a feed-forward condition the filter is as wrong as the law,
and it does not see the pushes.

**The zero-order hold.** The env holds the action over its period dt (in each rod's frame, n̂_j
turning with the rod). Two corrections:

1. a *discrete-time* condition: besides ψ_2 >= 0 at t, ψ_2 >= 0 at the state predicted at the
   end of the hold with ḧ held constant (h⁺ = h + ḣ dt + ½ ḧ dt², ḣ⁺ = ḣ + ḧ dt), i.e.
   ḧ (1 + k_1 dt + ½ k_0 dt²) + ḣ (k_1 + k_0 dt) + k_0 h >= 0. Both are bounds on ḧ, which is
   affine in a, so one row, the tighter bound, holds both;
2. a *buffer* δ (m, ``DEFAULT_BUFFER`` = 0.2 rod radius): every row uses h − δ, for what the
   constant-ḧ model misses (n̂_j turning, ∇h changing over the period) and for the RK4 substeps
   at which the env checks. Measured over 20 episodes of each Safe id (rod radius 1 cm): δ = 0
   collides in every episode, by at most 0.2 mm (the filter parks the forearm against the
   constraint, h -> δ, and the hold's error then crosses 0); δ = 1 mm and 2 mm collide in none,
   the smallest clearance 0.8 mm and 1.8 mm.

**The margin.** Only clearances h <= margin enter the QP. With ``margin=None`` (the default) it
is chosen each period so that a clearance beyond it cannot make its row bind at any action in
the box: δ + (A + k_1 v) / k_0, with v = 2 max_i |q̇_i|₁ a bound on |ḣ| and A a bound on |ḧ|
over the box (twice the largest |q̈_i|₁ the affine map allows, plus v²/ℓ_min for the
curvature). On FiveLink and SafeFold it covers the whole robot; it matters for large trees.

**The poles.** ``DEFAULT_RATES`` = (8, 8) 1/s. The ECBF keeps h >= 0 only from states with
ψ_1 = ḣ + p_1 h >= 0; from a random start closing fast, slow poles leave ψ_1 < 0 and recover it
too late. Measured on 20 episodes of each Safe id (seeds 1000-1019): (4, 4) and (5, 5) collide
in 1 of 20 on SafeFold-v0 (from 1 cm apart, every QP feasible); (8, 8), (12, 12) and (20, 20) in
none, at the same RMS edge error. On 50 more (seeds 2000-2049) (8, 8) collides in none on
SafeFold-v0 and in 1 on SafeFold3D-v0, from a start (seed 2008) whose forearms are 0.44 mm
apart and closing at 0.17 m/s: stopping in 0.44 mm needs ḧ >= 34 m/s², more than the inputs'
box gives, so no filter avoids that contact.

**The solver: ProxQP (proxsuite), through qpsolvers, with Clarabel as its rescue.** The QPs are
tiny (one variable per rod input, a few rows, a box), so a solve costs the solver's set-up, not
its iterations. Measured by ``benchmarks/safety_filter.py`` (full mode) on 300 binding QPs
recorded along SafeFold-v0 and SafeFold3D-v0 episodes of this filter (4 and 12 variables), on
the 2-core development machine with both cores busy with other work, median per QP through
``qpsolvers.solve_qp``: ProxQP 0.24 ms warm-started (0.36 ms cold; dense back-end), Clarabel
1.0 ms (an interior point, sparse, no warm start), OSQP 2.1 ms (OSQP 1.1's Python interface
builds a new solver and looks up its algebra back-ends on every call); only ProxQP leaves room
in the 1 ms budget for a whole step. No answer (or one off its rows or box by more than 1e-6)
on QPs another solver solved: of the 299 recorded ones ProxQP 0, Clarabel 0, OSQP 6; of 722
feasible random QPs of the same shape, ProxQP 3 (0.4%), Clarabel 0, OSQP 0. So the filter
passes a QP that ProxQP leaves unanswered to Clarabel (``RESCUE_SOLVER``) before it counts as
infeasible. With ``SOLVER_SETTINGS`` (tolerances 1e-9; ProxQP also checking its duality gap,
without which its answers were up to 7e-5 from the optimum) the answers agree to 1.4e-7 on
the recorded QPs. The box goes in as rows (:func:`box_rows`): ProxQP 0.8's own box constraints
gave answers 0.08 off the optimum on a QP with a row and a bound both active. The previous
period's solution is ProxQP's (and OSQP's) warm start (``initvals``). ``solver=`` takes any
installed qpsolvers name.

**Infeasible QPs.** With bounded inputs not every state of the safe set can be kept safe, and
then the hard QP is infeasible. The filter then solves the *least-violating* QP: slack s_c >= 0
on each row (rows scaled to unit norm in action space), min ‖a − a_nom‖² + ρ ‖s‖², ρ =
``slack_penalty`` (1e6): always feasible, it gives the action in the box that violates the CBF
rows least (in the squared sense), closest to the nominal one among those. Should the solver
fail on that too, a projected-gradient descent on the same objective from the clipped nominal
action gives the action: always finite, never NaN. :attr:`SafetyFilter.last` says which acted.

**Decentralized variant** (``decentralized=True``, the paper's network view): rod j chooses its
own input only, from the rows of its own pairs and obstacles only. First every rod meets its
share of each of its rows' required correction at once, a pair's correction split between its
two rods in proportion to |G_r,j|² (the least-norm split; as Wang, Ames & Egerstedt, *Safety
barrier certificates for collisions-free multirobot systems*, T-RO 2017, split theirs), every
other input at its nominal value; then ``DECENTRALIZED_SWEEPS`` rounds in which each rod in
turn meets its rows given its neighbours' latest inputs (a Gauss-Seidel sweep: rods upstream of
a pair move it too, which the split cannot see). In the plane a rod's problem is an interval
(no solver), in space a 2-variable QP. It is not the centralized QP's optimum, and where the
sweeps end with a row still violated :attr:`SafetyFilter.last` says ``"slack"``.

| name | what |
|---|---|
| :class:`SafetyFilter` | ``predict(obs)`` -> (filtered action, None), SB3-style |
| :meth:`SafetyFilter.filter` | the filtered action of a given nominal action at the env's state |
| :meth:`SafetyFilter.acceleration_map` | Q̈ = Q̈_0 + Σ a_i B_i from the kernel |
| :meth:`SafetyFilter.clearances` | the smooth clearances, gradients and curvatures |
| :meth:`SafetyFilter.cbf_rows` | the ECBF rows G a <= b |
| :class:`SafetyShield` | a ``gymnasium.Wrapper`` that filters every action |
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

try:
    import qpsolvers
except ImportError as e:  # the [safety] extra
    raise ImportError("sar_gym.safety_filter needs qpsolvers and its solvers, the [safety] extra: "
                      f"pip install 'sar-gym[safety]' (or -e '.[safety]' in a checkout): {e}"
                      ) from e

from sar_gym import geometry, kernel
from sar_gym.model import PROJECTED, TANGENTIAL, edge_inputs

__all__ = ["DEFAULT_BUFFER", "DEFAULT_RATES", "SOLVERS", "SOLVER_SETTINGS", "FilterReport",
           "SafetyFilter", "SafetyShield", "box_rows"]

Array = NDArray[np.float64]

# The solvers the filter was measured with (any qpsolvers name is accepted).
SOLVERS = ("proxqp", "osqp", "clarabel")
# Tried where the chosen solver gives no answer, before a QP counts as infeasible.
RESCUE_SOLVER = "clarabel"
# Tolerances tight enough that a solution meets its rows to ROW_TOL (the defaults leave 1e-5).
SOLVER_SETTINGS: dict[str, dict[str, Any]] = {
    # ProxQP stops on its residuals alone unless told to check the duality gap too: without it
    # its answers were up to 7e-5 off the optimum (feasible, but not the closest action)
    # iteration caps: on an ill-posed slack QP (rows violated by ~1e3 under a 30% mass error)
    # ProxQP's defaults (10 000 outer x 1 500 inner iterations) ran for minutes; a QP these caps
    # leave unsolved counts as failed and goes to the next solver, then the projected gradient
    "proxqp": {"eps_abs": 1e-9, "eps_rel": 0.0, "check_duality_gap": True,
               "eps_duality_gap_abs": 1e-10, "eps_duality_gap_rel": 0.0, "max_iter": 1000,
               "max_iter_in": 100},
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "polishing": True, "verbose": False,
             "max_iter": 20000},
    "clarabel": {"tol_gap_abs": 1e-9, "tol_gap_rel": 1e-9, "tol_feas": 1e-9, "max_iter": 200},
}
# ECBF poles p_1, p_2 (1/s): k_1 = p_1 + p_2, k_0 = p_1 p_2. Measured on the Safe tasks: slower
# poles brake earlier (safer, further from the nominal law), faster ones need more input than
# the box has when two rods approach fast.
DEFAULT_RATES = (8.0, 8.0)
# The buffer δ as a fraction of the rod radius (see the module docs, the zero-order hold).
DEFAULT_BUFFER = 0.2
SLACK_PENALTY = 1e6
# Rounds of the decentralized variant after its first, split pass (each rod in turn, given its
# neighbours' latest inputs: a Gauss-Seidel sweep over the rods).
DECENTRALIZED_SWEEPS = 5
# A row whose gradient in action space is below this (per unit action, in the row's units) is
# out of the inputs' reach: it is left out of the QP (and counted in FilterReport.unreachable).
REACH_TOL = 1e-9
# Row tolerance when checking a solver's answer (rows scaled to unit norm: action units).
ROW_TOL = 1e-6


@dataclass
class FilterReport:
    """What the last :meth:`SafetyFilter.filter` did.

    Attributes:
        status: ``"nominal"`` (no row binds: the nominal action itself), ``"qp"`` (the hard QP),
            ``"slack"`` (infeasible: the least-violating QP), ``"fallback"`` (the solver failed
            on that too: projected gradient).
        rows: the ECBF rows in the QP (one per smooth clearance within the margin that an
            input reaches: :meth:`SafetyFilter.cbf_rows`).
        unreachable: clearances within the margin left out because no input reaches them.
        violation: the largest row violation of the returned action (action units, 0 when
            feasible).
        correction: ‖a − a_nom‖ (a_nom clipped to the box).
        solve_time: seconds in the solver (0 when none was called).
        margin: the margin used (m).
    """

    status: str = "nominal"
    rows: int = 0
    unreachable: int = 0
    violation: float = 0.0
    correction: float = 0.0
    solve_time: float = 0.0
    margin: float = 0.0


def box_rows(G: Array, b: Array, lb: Array, ub: Array) -> tuple[Array, Array]:
    """G x <= b with the finite bounds lb <= x <= ub appended as rows. The QPs pass their box
    this way, not as qpsolvers' lb/ub: ProxQP 0.8's own box constraints returned answers 0.08
    off the optimum (and, checking its duality gap, no answer) on a 2-variable QP with a row and
    a bound both active, which it solves exactly with the bounds as rows."""
    eye = np.eye(len(lb))
    up, low = np.isfinite(ub), np.isfinite(lb)
    return (np.concatenate([G, eye[up], -eye[low]]),
            np.concatenate([b, ub[up], -lb[low]]))


def _check_positive(name: str, value: Any, allow_zero: bool = False) -> float:
    ok = isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)
    x = float(value) if ok else np.nan
    if not np.isfinite(x) or x < 0 or (x == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
    return x


class SafetyFilter:
    """A CBF-QP safety filter in front of a nominal policy (see the module docs for the maths).

    Args:
        env: a sar_gym single env (wrapped or not; not a vector env). The filter reads its
            current state (``env.unwrapped.state``, the true one, not the observation, so
            ``obs_noise`` does not reach it), system, rod radius, obstacles, and f_l(t) (from the
            env's step record: no public accessor has it) at every call, so it filters for the
            env it was given, whatever its ``collisions`` mode (with "off" it still keeps the
            rods of ``rod_radius`` apart).
        nominal: a policy with ``predict(obs, state, episode_start, deterministic)`` (SB3's
            signature), or None for the paper's law with the scenario's gains
            (:class:`~sar_gym.baselines.DecentralizedController`).
        rates: the ECBF poles (p_1, p_2) > 0, 1/s.
        buffer: δ, m, subtracted from every clearance; None: ``DEFAULT_BUFFER`` × rod radius.
        margin: clearances above it (m) are left out (inf: none); None: chosen each period
            (module docs).
        solver: a qpsolvers solver name (``SOLVERS``: ProxQP by measurement).
        slack_penalty: ρ of the least-violating QP.
        decentralized: each rod filters its own input with its own constraints (module docs).
        eps: the curvature's finite-difference step, s (Q ± eps Q̇).

    Raises:
        ValueError: on an env that is not a sar_gym single env, a nominal without ``predict``,
            non-positive rates, a negative buffer or margin, or an unknown solver.
    """

    def __init__(self, env: Any, nominal: Any = None, *,
                 rates: tuple[float, float] = DEFAULT_RATES, buffer: float | None = None,
                 margin: float | None = None, solver: str = "proxqp",
                 slack_penalty: float = SLACK_PENALTY, decentralized: bool = False,
                 eps: float = 1e-5) -> None:
        from sar_gym.baselines import DecentralizedController

        u = getattr(env, "unwrapped", None)
        spec = getattr(u, "sar_spec", None)
        if spec is None or not hasattr(u, "_batch"):
            raise ValueError(f"SafetyFilter needs a sar_gym single env (SAREnv, wrapped or not), "
                             f"got {env!r}")
        self.env = env
        self.unwrapped = u
        self.spec = spec
        if nominal is None:
            nominal = DecentralizedController(env)
        if not callable(getattr(nominal, "predict", None)):
            raise ValueError(f"nominal must be None or a policy with predict(obs), got "
                             f"{nominal!r}")
        self.nominal = nominal
        try:
            p1, p2 = rates
        except (TypeError, ValueError):
            raise ValueError(f"rates must be two ECBF poles (p_1, p_2) > 0 in 1/s, got "
                             f"{rates!r}") from None
        p1 = _check_positive("rates[0] (p_1, 1/s)", p1)
        p2 = _check_positive("rates[1] (p_2, 1/s)", p2)
        self.k1, self.k0 = p1 + p2, p1 * p2
        self.rates = (p1, p2)
        self._buffer = None if buffer is None else _check_positive("buffer (m)", buffer, True)
        if margin is not None and not (isinstance(margin, int | float | np.integer | np.floating)
                                       and not isinstance(margin, bool) and margin >= 0):
            raise ValueError(f"margin must be None or a number >= 0 (m; inf: every clearance), "
                             f"got {margin!r}")
        self.margin = None if margin is None else float(margin)
        if not isinstance(solver, str) or solver not in qpsolvers.available_solvers:
            raise ValueError(f"solver must be one of the installed qpsolvers solvers "
                             f"{qpsolvers.available_solvers}, got {solver!r}")
        self.solver = solver
        # where the chosen solver gives no answer, Clarabel (an interior point: slower, sure)
        # tries before the QP counts as infeasible (module docs, the solver)
        self._solvers = (solver,) + ((RESCUE_SOLVER,) if solver != RESCUE_SOLVER
                                     and RESCUE_SOLVER in qpsolvers.available_solvers else ())
        self.slack_penalty = _check_positive("slack_penalty", slack_penalty)
        if not isinstance(decentralized, bool | np.bool_):
            raise ValueError(f"decentralized must be a bool, got {decentralized!r}")
        self.decentralized = bool(decentralized)
        self.eps = _check_positive("eps (s)", eps)
        self.n_actions = int(spec.action_shape[0])
        self.per_rod = self.n_actions // spec.n_edges
        self.mode = PROJECTED if spec.action_mode == "projected" else TANGENTIAL
        self.a_max = float(u.config.conditions.actuator_limit)
        self.dt = float(spec.dt)
        self.last = FilterReport()
        self._warm: dict[tuple[int, int], Array] = {}
        self._ws: _Workspace | None = None
        self._obstacles = geometry.make_obstacles(u.obstacles, spec.dim)

    # -- the env's geometry -------------------------------------------------------------------
    @property
    def rod_radius(self) -> float:
        """The env's rod radius (m)."""
        return float(self.unwrapped.rod_radius)

    @property
    def obstacles(self) -> geometry.Obstacles:
        """The env's obstacles."""
        return self._obstacles

    @property
    def buffer(self) -> float:
        """δ (m): the given buffer, or DEFAULT_BUFFER × the rod radius."""
        return DEFAULT_BUFFER * self.rod_radius if self._buffer is None else self._buffer

    def _leader_force(self) -> Array:
        # f_l(t) at the current time, as the last step (or reset) reported it. The env keeps it
        # in its batch only (info["leader_force"] is not seen by predict).
        return np.array(self.unwrapped._batch.out.leader_force[0], dtype=float)

    # -- the affine dynamics ------------------------------------------------------------------
    def _workspace(self) -> _Workspace:
        """The buffers of this episode's system (rebuilt when the env draws another tree)."""
        system = self.unwrapped.system
        ws = self._ws
        if ws is None or ws.system is not system:
            ws = self._ws = _Workspace(system, self.n_actions, self.per_rod, self.mode,
                                       self.spec.u_max)
        return ws

    def acceleration_map(self, Q: Array, Qdot: Array, frame: Array | None = None,
                         f_l: Array | None = None) -> tuple[Array, Array]:
        """(Q̈_0 (n, d), B (n_actions, n, d)) with Q̈(a) = Q̈_0 + Σ_i a_i B_i at (Q, Q̇), for
        actions a inside the box (the env clips outside it).

        One batched call of each of the kernel's ``edge_inputs`` (u_j from the action),
        ``recursive_forces`` (F, eq. (proposed_controller)) and ``accelerations`` (Theorem 1)
        for the zero action and each unit action: exact, since Q̈ is affine in F and F in a.

        Args:
            Q, Qdot: the node positions and velocities (n, d).
            frame: each rod's frame vector b_j (n-1, d) for tangential inputs in space.
            f_l: the leader's force f_l(t) (d,); zero by default.

        Raises:
            ValueError: if the dynamics cannot be solved at (Q, Q̇) (a rod of zero length, a
                non-finite state).
        """
        ws = self._workspace()
        ws.Q[:] = Q
        ws.Qdot[:] = Qdot
        ws.inputs.frame[:] = 0.0 if frame is None else frame
        ws.f_l[:] = 0.0 if f_l is None else f_l
        tails = ws.parents[1:]  # r_ej = q_(j+1) − q_(parents[j+1]): Q_e = DᵀQ, eq. (Qe)
        ws.Qe[:] = Q[1:] - Q[tails]
        ws.Qe_dot[:] = Qdot[1:] - Qdot[tails]
        kernel.edge_inputs(ws.inputs, ws.Qe, ws.Qe_dot, ws.lengths, ws.U)
        kernel.recursive_forces(ws.model, ws.U, ws.f_l, ws.F)
        kernel.accelerations(ws.model, ws.Q, ws.Qdot, ws.F, ws.Qddot, ws.lam, ws.status)
        Qddot = ws.Qddot
        if ws.status.any() or not np.isfinite(Qddot).all():
            raise ValueError("the state's dynamics cannot be solved (a rod of zero length or a "
                             "non-finite state): " + kernel.STATUS_MESSAGES[kernel.SINGULAR])
        return Qddot[0].copy(), Qddot[1:] - Qddot[0]

    # -- the ECBF rows ------------------------------------------------------------------------
    def _auto_margin(self, Qdot: Array, A0: Array, Bm: Array) -> float:
        """The margin beyond which no row can bind in the box (module docs)."""
        # |ḣ| <= v: a pair's closest points move at most 2 max_i |q̇_i| apart (|·|_1 >= |·|_2)
        v = 2.0 * float(np.abs(Qdot).sum(1).max())
        # |ḧ| <= A: twice the largest |q̈_i| over the box, and the curvature, at most v²/ℓ_min
        acc = np.abs(A0).sum(1) + self.a_max * np.abs(Bm).sum(axis=(0, 2))
        A = 2.0 * float(acc.max()) + v * v / self._workspace().shortest
        return self.buffer + (A + self.k1 * v) / self.k0

    def clearances(self, Q: Array, Qdot: Array, margin: float = np.inf
                   ) -> tuple[Array, Array, Array, NDArray[np.int64], NDArray[np.int64]]:
        """The smooth clearances within ``margin`` behind the rows (module docs, the features):
        (h (c,), ∇h (c, n, d), Q̇ᵀ∇²hQ̇ (c,), what (c, 3), who (c, 2)). ``what`` rows are
        (0, j, k) for rod j against node k (an endpoint of a rod it pairs with), (1, j1, j2)
        for a rod pair's own clearance where its closest points are inside both rods, and
        (2, j, o) for rod j against obstacle o (the floor last); ``who`` the pair (j1, j2) or
        rod-obstacle (j, -1 - o) each belongs to, as in :func:`sar_gym.geometry.constraints`
        (a feature shared by several pairs names the first).

        One :func:`sar_gym.geometry.clearance_gradients` call evaluates every pair and every
        endpoint feature at Q and at Q ± εQ̇ (the curvature's central difference), on a tree of
        six copies of the nodes (:class:`_Workspace`); obstacles take one
        :func:`~sar_gym.geometry.obstacle_gradients` call at each of the three.
        """
        ws = self._workspace()
        n, k, m = ws.n, len(ws.pairs), len(ws.pairs) + len(ws.feats)
        nd = Q.size
        qd = Qdot.reshape(nd)
        eps = self.eps * ws.shortest / max(float(np.abs(qd).max()), 1e-12)
        stack = ws.stack  # (3, 2, n, d): Q, Q + εQ̇, Q − εQ̇, each twice
        stack[:, :] = Q
        stack[1] += eps * Qdot
        stack[2] -= eps * Qdot
        radius = self.rod_radius
        hs, gs = geometry.clearance_gradients(ws.stack_flat, ws.parents_stack, radius,
                                              ws.stack_pairs)
        # fold each block's gradient (a node and its copy) back onto the n nodes
        gs = gs.reshape(3, m, 3, 2, n, Q.shape[1])
        g0 = gs[0, :, 0, 0] + gs[0, :, 0, 1]
        g_diff = (gs[1, :, 1, 0] + gs[1, :, 1, 1]) - (gs[2, :, 2, 0] + gs[2, :, 2, 1])
        curv = g_diff.reshape(m, nd) @ qd / (2.0 * eps)
        hp, hf = hs[:k], hs[k:m]
        inner = hp <= margin
        if k:  # a pair's own clearance only where it is below all four endpoint features
            inner &= hp < hf[ws.feat_map].min(1) - 1e-12
        sel = np.concatenate([hf <= margin, inner])  # features first, then the pairs' own
        order = ws.row_order[sel]
        h, grad, cv = hs[order], g0[order], curv[order]
        what, who = ws.row_what[sel], ws.row_who[sel]
        obstacles = self.obstacles
        if obstacles.count:
            ho, go = geometry.obstacle_gradients(Q, ws.parents, radius, obstacles)
            j, o = np.nonzero(ho <= margin)
            if len(j):
                gp = geometry.obstacle_gradients(stack[1, 0], ws.parents, radius,
                                                 obstacles)[1][j, o]
                gm = geometry.obstacle_gradients(stack[2, 0], ws.parents, radius,
                                                 obstacles)[1][j, o]
                h = np.concatenate([h, ho[j, o]])
                grad = np.concatenate([grad, go[j, o]])
                cv = np.concatenate([cv, (gp - gm).reshape(len(j), nd) @ qd / (2.0 * eps)])
                what = np.concatenate([what, np.stack([np.full(len(j), 2), j, o], 1)])
                who = np.concatenate([who, np.stack([j, -1 - o], 1)])
        return h, grad, cv, what, who

    def cbf_rows(self, Q: Array, Qdot: Array, A0: Array, Bm: Array,
                 margin: float | None = None) -> tuple[Array, Array, NDArray[np.int64]]:
        """The ECBF rows G a <= b at (Q, Q̇) for the affine map (A0, Bm) of
        :meth:`acceleration_map`, in m/s² per unit action: one per smooth clearance of
        :meth:`clearances` within the margin that an input reaches (ψ_2 >= 0 at t and at the
        end of the hold, module docs); and for each row the rod pair (j1, j2) or rod-obstacle
        (j, -1 - o) it belongs to, as ``who`` of :func:`sar_gym.geometry.constraints` (a rod
        pair has up to five rows).

        Returns:
            (G (r, n_actions), b (r,), who (r, 2)).
        """
        m = self._auto_margin(Qdot, A0, Bm) if margin is None else margin
        self.last.margin = m
        h, grad, curv, _, who = self.clearances(Q, Qdot, m)
        nd = Q.size
        grad = grad.reshape(len(h), nd)
        beta = grad @ Bm.reshape(-1, nd).T  # ∂ḧ/∂a, (c, n_actions)
        # a row no input reaches (say, two joints that a rod holds apart) is left out
        reach = np.einsum("ci,ci->c", beta, beta) > REACH_TOL ** 2
        self.last.unreachable = len(h) - int(np.count_nonzero(reach))
        if not reach.all():
            h, grad, curv, who, beta = h[reach], grad[reach], curv[reach], who[reach], beta[reach]
        qd = Qdot.reshape(nd)
        hdot = grad @ qd
        drift = grad @ A0.reshape(nd) + curv  # ḧ at a = 0
        k0, k1, dt = self.k0, self.k1, self.dt
        hb = h - self.buffer
        c_end = 1.0 + k1 * dt + 0.5 * k0 * dt * dt
        # ψ_2 >= 0 at τ = 0 and at τ = dt: c_τ ḧ + e_τ ḣ + k0 (h − δ) >= 0 with c_0 = 1,
        # e_0 = k1, c_dt = c_end, e_dt = k1 + k0 dt. Both rows are ḧ = drift + β a >= a lower
        # bound (the same direction), so one row with the tighter bound holds both:
        # −β a <= drift + min(k1 ḣ + k0 (h − δ), ((k1 + k0 dt) ḣ + k0 (h − δ)) / c_end)
        bound = np.minimum(k1 * hdot + k0 * hb, ((k1 + k0 * dt) * hdot + k0 * hb) / c_end)
        return -beta, drift + bound, who

    # -- the QP ------------------------------------------------------------------------------
    def filter(self, a_nom: NDArray, obs: NDArray | None = None) -> NDArray[np.float64]:
        """The filtered action at the env's current state for the nominal action ``a_nom``
        (n_actions,): the solution of the ECBF-QP (module docs), a_nom itself (clipped to the
        box) when no row binds. :attr:`last` reports what was done.

        Args:
            a_nom: the nominal action.
            obs: the env's observation, for the rods' frames in space (default: the env's).

        Raises:
            ValueError: on an action of the wrong shape or not finite.
        """
        a = np.asarray(a_nom)
        if a.shape != (self.n_actions,) or a.dtype.kind not in "iuf":
            raise ValueError(f"the nominal action must be a real array of shape "
                             f"({self.n_actions},), got {a.dtype} {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"the nominal action must be finite, got {a!r}")
        a_nom = np.clip(a.astype(np.float64), -self.a_max, self.a_max)
        u = self.unwrapped
        state = u.state
        frame = None
        if self.spec.obs.frame:
            o = u.observation() if obs is None else obs
            frame = self.spec.obs.field(np.asarray(o, dtype=float), "frame")
        A0, Bm = self.acceleration_map(state.Q, state.Qdot, frame, self._leader_force())
        self.last = FilterReport()
        G, b, who = self.cbf_rows(state.Q, state.Qdot, A0, Bm, self.margin)
        self.last.rows = len(b)
        if len(b) == 0:
            return a_nom
        # every row at unit norm in action space (rows no input reaches are already out)
        norm = np.sqrt(np.einsum("ci,ci->c", G, G))
        G, b = G / norm[:, None], b / norm
        if np.all(G @ a_nom <= b):
            return a_nom  # the QP's unconstrained minimiser is feasible: the nominal action
        if self.decentralized:
            out = self._decentralized(G, b, who, a_nom)
        else:
            out = self._solve(G, b, a_nom, key=(0, self.n_actions))
        self.last.violation = float(max(0.0, np.max(G @ out - b)))
        self.last.correction = float(np.linalg.norm(out - a_nom))
        return out

    def _solve(self, G: Array, b: Array, a_nom: Array, key: tuple[int, int]) -> Array:
        """min ‖a − a_nom‖² s.t. G a <= b, |a| <= a_max; the least-violating action when that
        is infeasible. ``key`` names the warm start (the slice of inputs solved for)."""
        k = len(a_nom)
        lb, ub = np.full(k, -self.a_max), np.full(k, self.a_max)
        P = np.eye(k)
        t0 = time.perf_counter()
        x = None
        for solver in self._solvers:  # the chosen one, then Clarabel where it failed
            x = self._qp(P, -a_nom, G, b, lb, ub, self._warm.get(key), solver)
            if x is not None and np.all(G @ x <= b + ROW_TOL):
                break
            x = None
        if x is not None:
            self.last.status = "qp"
        else:  # infeasible: slack s >= 0 per row, ρ ‖s‖²
            r = len(b)
            P2 = np.diag(np.r_[np.ones(k), np.full(r, self.slack_penalty)])
            G2 = np.hstack([G, -np.eye(r)])
            lb2, ub2 = np.r_[lb, np.zeros(r)], np.r_[ub, np.full(r, np.inf)]
            z = None
            for solver in self._solvers:
                z = self._qp(P2, np.r_[-a_nom, np.zeros(r)], G2, b, lb2, ub2, None, solver)
                if z is not None:
                    break
            if z is not None:
                x, self.last.status = z[:k], "slack"
            else:
                x, self.last.status = self._projected_gradient(G, b, a_nom), "fallback"
        self.last.solve_time += time.perf_counter() - t0
        x = np.clip(x, lb, ub)
        self._warm[key] = x
        return x

    def _qp(self, P: Array, q: Array, G: Array, b: Array, lb: Array, ub: Array,
            init: Array | None, solver: str) -> Array | None:
        """min ½xᵀPx + qᵀx s.t. G x <= b, lb <= x <= ub through qpsolvers' ``solver``, or None
        (no answer, infeasible, or not finite)."""
        G, b = box_rows(G, b, lb, ub)
        kwargs: dict[str, Any] = dict(SOLVER_SETTINGS.get(solver, {}))
        if init is not None and solver != "clarabel":  # Clarabel takes no warm start
            kwargs["initvals"] = init
        if solver not in qpsolvers.dense_solvers:  # OSQP, Clarabel: CSC matrices
            import scipy.sparse as sp

            P, G = sp.csc_matrix(P), sp.csc_matrix(G)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a solver's complaint becomes a None here
            try:
                x = qpsolvers.solve_qp(P, q, G, b, solver=solver, **kwargs)
            except Exception:  # a solver error counts as a failed solve
                return None
        if x is None or not np.all(np.isfinite(x)):
            return None
        return np.asarray(x, dtype=float)

    def _projected_gradient(self, G: Array, b: Array, a_nom: Array, iters: int = 500) -> Array:
        """The least-violating QP's objective, ‖a − a_nom‖²/ρ + ‖max(0, G a − b)‖², by
        projected gradient descent in the box from a_nom: finite whatever the rows."""
        a = a_nom.copy()
        step = 1.0 / (float(np.linalg.norm(G, 2)) ** 2 + 1.0 / self.slack_penalty)
        for _ in range(iters):
            grad = (a - a_nom) / self.slack_penalty + G.T @ np.maximum(0.0, G @ a - b)
            a = np.clip(a - step * grad, -self.a_max, self.a_max)
        return a

    def _decentralized(self, G: Array, b: Array, who: NDArray[np.int64],
                       a_nom: Array) -> Array:
        """Each rod's own QP: its input only, its own rows; first a pair's correction split
        between its two rods, then :data:`DECENTRALIZED_SWEEPS` rounds in which each rod in turn
        meets its rows given its neighbours' latest inputs (module docs)."""
        out = a_nom.copy()
        k, ne = self.per_rod, self.spec.n_edges
        Gr = G.reshape(len(b), ne, k)
        # each rod of a pair takes the share of the correction that its reach gives it,
        # |G_r,j|² / (|G_r,j1|² + |G_r,j2|²): the least-norm split between the two
        reach = np.sum(Gr ** 2, axis=2)  # (rows, n_edges)
        rows = np.arange(len(b))
        mine = reach[rows, who[:, 0]]
        theirs = np.where(who[:, 1] >= 0, reach[rows, np.maximum(who[:, 1], 0)], 0.0)
        total = np.where(mine + theirs > 0, mine + theirs, 1.0)
        deficit = G @ a_nom - b  # > 0: the row is violated by the nominal action
        owned = [(who[:, 0] == j) | (who[:, 1] == j) for j in range(ne)]
        for sweep in range(1 + DECENTRALIZED_SWEEPS):
            for j in range(ne):
                own = owned[j]
                if not own.any():
                    continue
                sl = slice(k * j, k * (j + 1))
                Gj = Gr[own, j]
                if sweep == 0:  # G_r,j (a_j − a_nom,j) <= −share_r,j · deficit_r
                    bj = Gj @ a_nom[sl] - reach[own, j] / total[own] * deficit[own]
                else:  # G_r,j a_j <= b_r − Σ_(i≠j) G_r,i a_i, the others' latest inputs
                    bj = b[own] - G[own] @ out + Gj @ out[sl]
                # the split pass starts from the nominal input, the sweeps from the latest one
                # (so that a sweep only moves a rod as far as its rows need)
                start = a_nom[sl] if sweep == 0 else out[sl]
                if np.all(Gj @ start <= bj):
                    out[sl] = start
                    continue
                norm = np.linalg.norm(Gj, axis=1)
                keep = norm > REACH_TOL
                if not keep.any():
                    continue
                Gj, bj = Gj[keep] / norm[keep, None], bj[keep] / norm[keep]
                if k == 1:
                    out[sl] = self._interval(Gj[:, 0], bj, start[0])
                else:
                    x = self._polygon(Gj, bj, start) if k == 2 else None
                    out[sl] = (x if x is not None
                               else self._solve(Gj, bj, start, key=(k * j, k * (j + 1))))
            if np.all(G @ out <= b + ROW_TOL):
                break
        self.last.status = "qp" if np.all(G @ out <= b + ROW_TOL) else "slack"
        return out

    def _polygon(self, G: Array, b: Array, a0: Array) -> Array | None:
        """min ‖a − a0‖² s.t. G a <= b, |a| <= a_max in two variables, exactly: the closest of
        a0, its projections onto each edge line and the lines' crossings that are feasible (a
        projection onto a convex polygon lies at one of them); None when none is feasible."""
        lines = np.concatenate([G, np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])])
        rhs = np.concatenate([b, np.full(4, self.a_max)])
        norm2 = np.einsum("li,li->l", lines, lines)
        edge = a0 - ((lines @ a0 - rhs) / norm2)[:, None] * lines  # onto each line
        i, j = np.triu_indices(len(rhs), k=1)
        det = lines[i, 0] * lines[j, 1] - lines[i, 1] * lines[j, 0]
        ok = np.abs(det) > 1e-12
        i, j, det = i[ok], j[ok], det[ok]
        vertex = np.stack([(rhs[i] * lines[j, 1] - rhs[j] * lines[i, 1]) / det,
                           (lines[i, 0] * rhs[j] - lines[j, 0] * rhs[i]) / det], axis=1)
        cand = np.concatenate([a0[None], edge, vertex])
        feasible = np.all(cand @ lines.T <= rhs + ROW_TOL * np.sqrt(norm2), axis=1)
        if not feasible.any():
            return None
        cand = cand[feasible]
        return cand[np.argmin(np.sum((cand - a0) ** 2, axis=1))]

    def _interval(self, g: Array, b: Array, a0: float) -> Array:
        """min (a − a0)² s.t. g a <= b, |a| <= a_max in one variable: the interval's closest
        point, or, when it is empty, the point of least squared violation."""
        lo, hi = -self.a_max, self.a_max
        up = g > 0
        hi_c = np.min(b[up] / g[up]) if up.any() else hi
        lo_c = np.max(b[~up] / g[~up]) if (~up).any() else lo
        lo2, hi2 = max(lo, lo_c), min(hi, hi_c)
        if lo2 <= hi2:
            return np.array([min(max(a0, lo2), hi2)])
        self.last.status = "slack"
        # least squares of the violations (rows at unit norm, so |g| = 1): a piecewise
        # quadratic, minimised at the mean of the two bounds it is torn between
        return np.array([min(max(0.5 * (lo_c + hi_c), lo), hi)])

    # -- the policy ---------------------------------------------------------------------------
    def predict(self, observation: NDArray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], None]:
        """SB3's policy interface: ``(filtered action, None)`` for the env's current
        observation, (obs size,) or (1, obs size); ``nominal.predict`` gets the same
        arguments.

        Raises:
            ValueError: on an observation of the wrong shape or not finite.
        """
        size = self.spec.obs.size
        obs = np.asarray(observation)
        if obs.shape not in ((size,), (1, size)) or obs.dtype.kind not in "iuf":
            raise ValueError(f"observation must be a real array of shape ({size},) or (1, {size})"
                             f" (the filter acts on its env's one state), got {obs.dtype} "
                             f"{obs.shape}")
        if not np.all(np.isfinite(obs)):
            raise ValueError("observation must be finite")
        a_nom, _ = self.nominal.predict(obs, state, episode_start, deterministic)
        a = self.filter(np.asarray(a_nom, dtype=float).reshape(self.n_actions))
        a32 = a.astype(np.float32)
        return (a32 if obs.ndim == 1 else a32[None]), None


class SafetyShield(gym.Wrapper):
    """A ``gymnasium.Wrapper`` that replaces every action by :class:`SafetyFilter`'s filtered
    one (the action as nominal): the agent keeps its own action, the env receives the safe one.

    ``info`` gains ``shield_status`` (:attr:`FilterReport.status`) and ``shield_correction``
    (‖a_safe − clip(a)‖). Args are :class:`SafetyFilter`'s (less ``nominal``).
    """

    def __init__(self, env: gym.Env, **filter_kwargs: Any) -> None:
        super().__init__(env)
        if "nominal" in filter_kwargs:
            raise ValueError("SafetyShield filters the agent's actions: it takes no nominal")
        self.safety_filter = SafetyFilter(env, _NoNominal(), **filter_kwargs)

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        f = self.safety_filter
        a = np.asarray(action)
        safe = f.filter(a.reshape(f.n_actions) if a.size == f.n_actions else a)
        obs, reward, terminated, truncated, info = self.env.step(safe.reshape(a.shape))
        info["shield_status"] = f.last.status
        info["shield_correction"] = f.last.correction
        return obs, reward, terminated, truncated, info


class _Workspace:
    """The kernel's records and buffers for :meth:`SafetyFilter.acceleration_map` on one
    system: row 0 the zero action, row 1 + i the unit action e_i (u_max · e_i in m/s²)."""

    def __init__(self, system: Any, n_actions: int, per_rod: int, mode: int,
                 u_max: float) -> None:
        n, d, ne = system.n_nodes, system.dim, system.n_edges
        B = n_actions + 1
        self.system = system
        self.model = system.model
        self.lengths = np.ascontiguousarray(system.lengths, dtype=float)
        self.parents = np.ascontiguousarray(system.tree.parents, dtype=np.int64)
        self.shortest = float(np.min(system.lengths))
        self.pairs = geometry.collision_pairs(self.parents)
        self.n = n
        self._stack_tree(n)
        W = np.zeros((B, n_actions))
        W[1:] = np.eye(n_actions) * u_max
        self.inputs = edge_inputs(mode, ne, d, w=W.reshape(B, ne, per_rod),
                                  frame=np.zeros((B, ne, d)), batch=(B,))
        self.Q, self.Qdot, self.F, self.Qddot = (np.zeros((B, n, d)) for _ in range(4))
        self.Qe, self.Qe_dot, self.U = (np.zeros((B, ne, d)) for _ in range(3))
        self.f_l = np.zeros((B, d))
        self.lam = np.zeros((B, ne))
        self.status = np.zeros(B, dtype=np.int64)

    def _stack_tree(self, n: int) -> None:
        """The tree that :meth:`SafetyFilter.clearances` evaluates in one geometry call.

        A rod pair's clearance h = min over its closest features is not smooth: where the
        closest points move from one feature to another (an endpoint of one rod to an endpoint
        of the other, say), ḣ jumps, and a CBF on h alone is blind to the feature about to
        become the closest. Each pair's four endpoint features (an endpoint of one rod against
        the other rod: a point to a segment, C¹ outside it) are the segment clearance of the
        rod against a rod of *zero length* at that node. The tree has six blocks of n nodes:
        Q, a copy of Q with node n + k hung from node k (rod n - 1 + k: zero length at node
        k), then the same two blocks at Q + εQ̇ and at Q − εQ̇ (their roots hung from node 0;
        the rods that join the blocks are never paired). Rod j of block 2b is rod 2bn + j, its
        zero-length rods 2bn + n - 1 + k.
        """
        p = self.parents
        parents = np.empty(6 * n, dtype=np.int64)
        for blk in (0, 2, 4):
            parents[blk * n:(blk + 1) * n] = p + blk * n
            parents[(blk + 1) * n:(blk + 2) * n] = np.arange(n) + blk * n
            parents[blk * n] = 0 if blk else -1
        self.parents_stack = parents
        self.stack = np.zeros((3, 2, n, self.system.dim))
        self.stack_flat = self.stack.reshape(6 * n, self.system.dim)  # a view: one buffer
        # each pair's four endpoint features (rod j, node k), once each (a node may end several
        # rods): feat_what (f, 3) rows (0, j, k); feat_map (pairs, 4) into them
        j1, j2 = self.pairs[:, 0], self.pairs[:, 1]
        every = np.stack([np.stack([j1, p[j2 + 1]], 1), np.stack([j1, j2 + 1], 1),
                          np.stack([j2, p[j1 + 1]], 1), np.stack([j2, j1 + 1], 1)],
                         1).reshape(-1, 2)
        feats, first, inverse = np.unique(every, axis=0, return_index=True,
                                          return_inverse=True)
        self.feats = feats
        self.feat_map = inverse.reshape(-1, 4)
        feat_owner = np.repeat(self.pairs, 4, axis=0)[first]  # the first pair of each
        rows = []
        for blk in (0, 2, 4):
            base = blk * n
            rows += [self.pairs + base,
                     np.c_[feats[:, 0] + base, feats[:, 1] + base + n - 1]]
        self.stack_pairs = np.ascontiguousarray(np.concatenate(rows), dtype=np.int64)
        # the rows clearances() may return, features first then the pairs' own: where each
        # is in a block of stack_pairs, what it is and whose
        k, f = len(self.pairs), len(feats)
        self.row_order = np.r_[k + np.arange(f), np.arange(k)].astype(np.int64)
        self.row_what = np.concatenate([np.c_[np.zeros(f, np.int64), feats],
                                        np.c_[np.ones(k, np.int64), self.pairs]])
        self.row_who = np.concatenate([feat_owner, self.pairs]).astype(np.int64)


class _NoNominal:
    """The shield's stand-in nominal policy: the shield passes the agent's action itself."""

    def predict(self, *args: Any, **kwargs: Any) -> None:
        raise RuntimeError("SafetyShield filters the agent's action; call filter(a) instead")
