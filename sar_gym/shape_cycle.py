"""The falling cat by hand: a shape cycle that turns a free planar chain (issue 22, Reorient-v0).

A free SAR tree in the plane with g = 0, no leader force and internal joint torques only keeps
its centre of mass and its angular momentum L = Σ_i m_i (q_i − c) × q̇_i, zero from rest. Its
orientation can still change: with L = 0 the rod angles obey dθ_0 = a(α) · dα, a connection on
the shape space of the relative joint angles α_j = θ_j − θ_up(j), so a closed loop of shapes
turns the whole body by ∮ a · dα = ∬ curl a dα_1 dα_2 (Stokes): a geometric phase, fixed by the
loop and not by its speed. With one shape angle a loop encloses no area and turns nothing.

:class:`ShapeCycleController` tracks such a loop with a joint-space PD; :func:`net_turn` runs it
through the compiled kernel (:func:`sar_gym.kernel.integrate`, mode JOINT_TORQUE) and measures the
turn. Open loop it turns every start by the same angle, so it misses the target by the start's
own rotation; with ``feedback`` it is closed on the turn: the loop is scaled as it runs by the
turn error it would end with (:meth:`ShapeCycleController.predicted_error`), and on Reorient-v0
it then ends within 0.06 mm (:data:`REORIENT_FEEDBACK`).

On the Reorient chain (four 1 kg masses, rods of 0.5 m) curl a is odd in α (a loop about
the straight chain turns nothing) and largest where both joints bend the same way and the chain
curls up, so the loop lies in the quadrant α_1, α_2 > 0, short of the fold where the end rods
would meet. The defaults (:data:`REORIENT_CYCLE`) turn it by +92° in 8 s, from the task's start
shape back into it.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sar_gym import kernel
from sar_gym.dynamics import SARSystem
from sar_gym.envs.spec import ObsLayout
from sar_gym.envs.tasks import default_substeps
from sar_gym.model import JOINT_TORQUE, Trace, edge_inputs, exogenous
from sar_gym.scenarios import REORIENT

__all__ = ["LOOP_SCALE", "REORIENT_CYCLE", "REORIENT_FEEDBACK", "CycleRun", "ShapeCycleController",
           "net_turn", "orientation_error", "shape_angles"]

Array = NDArray[np.float64]

# The hand-made cycle for Reorient-v0 (measured in tests/test_shape_cycle.py): from the task's
# start shape (rod angles REORIENT["start"]: α = (1, −1)) a 0.75 s move onto the loop, 3 loops in
# 6.5 s, the move back: +92° in 8 s, never at the torque limit. The loop α_d = c + A (cos φ,
# cos(φ − 3π/4)) is an ellipse along the anti-diagonal, along the fold where rods 0 and 2 would
# meet (they stay >= 0.23 m apart). Clockwise in (α_1, α_2) turns the body counter-clockwise (+).
REORIENT_CYCLE: dict[str, Any] = {
    "start": tuple(np.diff(REORIENT["start"])), "center": (1.3, 1.3), "amplitude": (1.25, 1.25),
    "phase0": -1.3, "lag": 3 * np.pi / 4, "direction": -1, "cycles": 3, "seconds": 8.0,
    "transfer": 0.75, "kp": 60.0, "kd": 2.5, "torque_max": 8.0}
# The closed loop's gain g (``feedback``), per rad of predicted turn error; chosen on validation
# episodes (tests/test_shape_cycle.py measures the held-out ones).
REORIENT_FEEDBACK = 4.0
# The loop's scale 1 − g ê w is kept within these bounds. Above, a larger loop folds the chain
# onto itself: on validation episodes a cap of 1.75 let two rods come within 2 mm, 1.5 within
# 1 mm; at 1.35 they keep 53 mm (the open loop 233 mm), at the same final errors.
LOOP_SCALE = (0.25, 1.35)


def _ease(u: Array) -> tuple[Array, Array]:
    """s(u) = u − sin(2πu)/(2π) on [0, 1] and s'(u) = 1 − cos(2πu): 0 → 1 at rest at both ends."""
    u = np.clip(u, 0.0, 1.0)
    return u - np.sin(2 * np.pi * u) / (2 * np.pi), 1.0 - np.cos(2 * np.pi * u)


def _upstream(system: SARSystem) -> NDArray[np.int64]:
    """Per joint rod j, the rod its motor pushes against (the contract's −τ_j): the parent rod,
    or the first rod leaving the free root."""
    parents = system.tree.parents
    first = int(np.flatnonzero(parents[1:] == 0)[0])
    return np.array([parents[j + 1] - 1 if parents[j + 1] else first for j in system.joints])


def shape_angles(system: SARSystem, Qe: ArrayLike, Qe_dot: ArrayLike) -> tuple[Array, Array]:
    """The shape α_j = θ_j − θ_up(j) (wrapped to (−π, π]) and α̇_j = ω_j − ω_up(j) of a planar
    system's joints, from edge coordinates (..., n-1, 2) and rates, with the rod angles
    θ = atan2(r_y, r_x) and ω = (r × ṙ)/|r|² (scale-free: rows in rod lengths do as well)."""
    r, v = np.asarray(Qe, dtype=float), np.asarray(Qe_dot, dtype=float)
    theta = np.arctan2(r[..., 1], r[..., 0])
    omega = _cross(r, v) / np.sum(r * r, axis=-1)
    j, up = system.joints, _upstream(system)
    return np.angle(np.exp(1j * (theta[..., j] - theta[..., up]))), omega[..., j] - omega[..., up]


class ShapeCycleController:
    """Joint-space PD with velocity feed-forward along a closed loop of shapes.

    τ = clip(k_p (α_d − α) + k_d (α̇_d − α̇), ±torque_max) on the motors of ``system.joints``
    (τ_j turns rod j by +τ_j and its upstream rod by −τ_j, so it does the work τ_j dα_j). The
    reference α_d(t): a ``transfer``-second move from ``start`` to the loop's first point, then
    ``cycles`` loops α_d,k = c_k + A_k cos(φ − k ψ) (ψ = ``lag``; ψ = π/2 is the ellipse
    c + (A_1 cos φ, A_2 sin φ)) with φ = φ_0 + 2π N σ s(u), u the fraction of the time between
    the two moves, the move back, then ``start`` held; s (:func:`_ease`) starts and stops each
    part at rest. σ = ``direction`` = +1 runs the loop counter-clockwise in the (α_1, α_2) plane
    (for 0 < ψ < π), −1 clockwise; reversing it reverses the turn.

    Args:
        system: a planar SAR system (its joints, their upstream rods).
        start: the start (and end) shape, one angle per joint; None starts on the loop.
        center, amplitude: c and A, rad, one per joint. phase0: φ_0, rad. lag: ψ, rad.
        direction: σ, ±1. cycles: N. seconds: the whole motion, s. transfer: each move, s.
        kp, kd: the PD gains, N m/rad and N m s/rad. torque_max: the clip, N m.
        feedback: g, per rad of predicted turn error; 0 (default) runs the open loop, g > 0
            closes it on the turn (:meth:`desired`, :meth:`predicted_error`; Reorient-v0:
            :data:`REORIENT_FEEDBACK`), which needs the reference (the observation has it).
        dt: the control period of :meth:`predict`'s clock, s.
        substeps: RK4 steps per period of the nominal run (:meth:`nominal`); None: the envs'
            own, :func:`sar_gym.envs.tasks.default_substeps` (2 at dt = 0.02 s).

    Raises:
        ValueError: naming a bad argument.
    """

    def __init__(self, system: SARSystem, *, start: ArrayLike | None = REORIENT_CYCLE["start"],
                 center: ArrayLike = REORIENT_CYCLE["center"],
                 amplitude: ArrayLike = REORIENT_CYCLE["amplitude"],
                 phase0: float = REORIENT_CYCLE["phase0"], lag: float = REORIENT_CYCLE["lag"],
                 direction: int = REORIENT_CYCLE["direction"],
                 cycles: int = REORIENT_CYCLE["cycles"], seconds: float = REORIENT_CYCLE["seconds"],
                 transfer: float = REORIENT_CYCLE["transfer"], kp: float = REORIENT_CYCLE["kp"],
                 kd: float = REORIENT_CYCLE["kd"],
                 torque_max: float = REORIENT_CYCLE["torque_max"], feedback: float = 0.0,
                 dt: float = 0.02, substeps: int | None = None) -> None:
        if not isinstance(system, SARSystem) or system.dim != 2 or len(system.joints) == 0:
            raise ValueError(f"system must be a planar SARSystem with a joint, got {system!r}")
        k = len(system.joints)

        def vec(name: str, x: ArrayLike) -> Array:
            a = np.asarray(x, dtype=float)
            if a.shape != (k,) or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be {k} finite angles (one per joint), got {x!r}")
            return a
        self.center, self.amplitude = vec("center", center), vec("amplitude", amplitude)
        if not np.isfinite(lag):
            raise ValueError(f"lag must be a finite angle, got {lag!r}")
        psi = float(lag) * np.arange(k)
        self._psi = psi
        self.phase0 = float(phase0)
        self.first = self.center + self.amplitude * np.cos(self.phase0 - psi)
        self.start = self.first.copy() if start is None else vec("start", start)
        if direction not in (1, -1):
            raise ValueError(f"direction must be +1 or -1, got {direction!r}")
        if int(cycles) != cycles or cycles < 0:
            raise ValueError(f"cycles must be a whole number >= 0, got {cycles!r}")
        for name, x in (("transfer", transfer), ("kp", kp), ("kd", kd), ("feedback", feedback)):
            if not (np.isfinite(x) and x >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {x!r}")
        if not (np.isfinite(seconds) and seconds > 2 * transfer):
            raise ValueError(f"seconds must exceed 2 * transfer = {2 * transfer}, got {seconds!r}")
        for name, x in (("torque_max", torque_max), ("dt", dt)):
            if not (np.isfinite(x) and x > 0):
                raise ValueError(f"{name} must be finite and > 0, got {x!r}")
        self.system, self.direction, self.cycles = system, int(direction), int(cycles)
        self.seconds, self.transfer = float(seconds), float(transfer)
        self.kp, self.kd, self.torque_max, self.dt = float(kp), float(kd), float(torque_max), dt
        self.feedback = float(feedback)
        if substeps is None:
            substeps = default_substeps(dt, int(system.tree.depth.max()))
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        self.substeps = int(substeps)
        self.layout = ObsLayout(system.n_edges, 2)
        self._clock = np.zeros(0)
        self._nominal: Array | None = None
        self._turn: float | None = None

    def nominal(self) -> Array:
        """Q_nom(k dt), (K + 1, n, 2) for k = 0 .. K = round(seconds / dt): the open loop's nodes
        from rest in ``start`` (centre of mass at 0, the first rod along x), period by period
        through the kernel as :func:`net_turn` runs it (``substeps`` RK4 steps a period);
        computed once."""
        if self._nominal is None:
            steps = round(self.seconds / self.dt)
            Q = [_at_rest(self.system, self.start)]
            Q += [q.copy() for _, q, _, _ in _rollout(self.system, self, steps, self.dt,
                                                        self.substeps)]
            self._nominal = np.array(Q)
            self._nominal.flags.writeable = False
        return self._nominal

    def predicted_error(self, Qe: ArrayLike, Qe_desired: ArrayLike, t: float) -> float:
        """ê(t) = φ(Q_nom(t) → Q) + φ(Q_d → Q_nom(T)), rad: the signed turn error the open loop
        would end with from here. The body is φ(Q_nom(t) → Q) off the nominal run now; with the
        angular momentum zero the rest of the loop turns it as it turns the nominal, so it ends
        that far off the nominal end, which lies φ(Q_d → Q_nom(T)) off the reference. Both terms
        are rotations in the plane, so ê does not depend on the frame of the nominal run.
        Qe, Qe_desired: the edge coordinates (n-1, 2) in metres and the held reference's."""
        tree, nominal = self.system.tree, self.nominal()
        Q, Q_d = tree.nodes_from_edges(Qe), tree.nodes_from_edges(Qe_desired)
        k = min(max(round(t / self.dt), 0), len(nominal) - 1)
        return float(_signed_turn(self.system, nominal[k], Q)
                     + _signed_turn(self.system, Q_d, nominal[-1]))

    def desired(self, t: float, turn_error: float = 0.0) -> tuple[Array, Array]:
        """α_d(t) and α̇_d(t), (n_joints,) each. With ``feedback`` g > 0 and a predicted turn
        error ê (:meth:`predicted_error`), the loop is scaled about its centre by
        ρ = clip(1 − g σ_turn ê sin²(π u), LOOP_SCALE), σ_turn the sign of the open loop's turn
        and u the fraction of the loops' time gone: a larger loop encloses more area and turns
        further (the geometric phase), and the window sin²(π u) leaves the loop's two ends,
        where it joins the moves, unchanged. The feed-forward α̇_d is the scaled loop's at a
        fixed ρ (ρ's own rate, slow beside the loop's, is left out)."""
        T0, T1 = self.transfer, self.seconds - self.transfer
        if t < T0 or t >= T1:  # the move out, the move back, the hold
            u = 1.0 if T0 == 0 else (t - T1 if t >= T1 else t) / T0
            s, ds = _ease(np.array(u))
            if t >= T1:
                s, ds = 1.0 - s, -ds
            gap = self.first - self.start
            return self.start + s * gap, (ds / T0 if T0 > 0 else 0.0) * gap
        u = (t - T0) / (T1 - T0)
        s, ds = _ease(np.array(u))
        turns = 2 * np.pi * self.cycles * self.direction
        phi, dphi = self.phase0 + turns * s, turns * ds / (T1 - T0)
        rho = 1.0
        if self.feedback > 0 and turn_error != 0:
            sign = np.sign(self.open_loop_turn())  # nonzero: checked when the loop closed
            rho = float(np.clip(1.0 - self.feedback * sign * turn_error * np.sin(np.pi * u) ** 2,
                                *LOOP_SCALE))
        return (self.center + rho * self.amplitude * np.cos(phi - self._psi),
                -rho * self.amplitude * np.sin(phi - self._psi) * dphi)

    def open_loop_turn(self) -> float:
        """The open loop's turn, rad (REORIENT_CYCLE: +92°): φ(Q_nom(0) → Q_nom(t)) unwrapped
        period by period, as :func:`net_turn` measures it, so it may exceed π. (Not the sum of
        the best rotations between successive periods: with L = 0 each of those is nothing to
        first order, the mass-weighted best rotation of a small motion being L / I.)"""
        if self._turn is None:
            nominal = self.nominal()
            self._turn = float(np.unwrap(_signed_turn(self.system, nominal[0], nominal))[-1])
        return self._turn

    def _pd(self, Qe: ArrayLike, Qe_dot: ArrayLike, t: float,
            Qe_desired: ArrayLike | None = None) -> Array:
        """The PD's torques before the clip; the closed loop where ``feedback`` > 0 and the
        reference ``Qe_desired`` is given, else the open loop."""
        a, a_dot = shape_angles(self.system, Qe, Qe_dot)
        e = 0.0
        if self.feedback > 0 and Qe_desired is not None:
            e = self.predicted_error(Qe, Qe_desired, t)
        a_d, a_d_dot = self.desired(t, e)
        return self.kp * np.angle(np.exp(1j * (a_d - a))) + self.kd * (a_d_dot - a_dot)

    def torques(self, Qe: ArrayLike, Qe_dot: ArrayLike, t: float,
                Qe_desired: ArrayLike | None = None) -> Array:
        """τ (n_joints,), N m, at time t for edge coordinates Qe and rates Qe_dot (n-1, 2), in
        metres; with ``feedback`` > 0 also the held reference's edge coordinates ``Qe_desired``
        (n-1, 2), which the closed loop steers the turn to.

        Raises:
            ValueError: ``feedback`` > 0 and no ``Qe_desired``.
        """
        if self.feedback > 0 and Qe_desired is None:
            raise ValueError("the closed loop (feedback > 0) steers the turn to the reference: "
                             "pass its edge coordinates Qe_desired, shape "
                             f"({self.system.n_edges}, 2)")
        if self.feedback > 0 and (self.cycles == 0 or abs(self.open_loop_turn()) < 1e-3):
            raise ValueError("the closed loop (feedback > 0) scales a loop that turns the body, "
                             f"but this one turns it by {self.open_loop_turn():.2e} rad "
                             f"(cycles={self.cycles}): give it cycles >= 1 and an amplitude")
        return np.clip(self._pd(Qe, Qe_dot, t, Qe_desired), -self.torque_max, self.torque_max)

    def reset(self) -> None:
        """Restart :meth:`predict`'s clocks at t = 0."""
        self._clock = np.zeros(0)

    def predict(self, observation: ArrayLike, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], None]:
        """SB3's policy interface on a joint-torque env's observation (one or a batch): actions
        τ/torque_max, one per motor in rod order (make the env with this ``torque_max`` and every
        joint actuated). The observation has no time, so each row keeps a clock that advances
        ``dt`` per call and restarts where ``episode_start`` is true (and at :meth:`reset`)."""
        obs = np.asarray(observation, dtype=float)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.layout.size:
            raise ValueError(f"observation must have shape ({self.layout.size},) or "
                             f"(B, {self.layout.size}), got {obs.shape}")
        rows = obs.reshape(-1, self.layout.size)
        if len(self._clock) != len(rows):
            self._clock = np.zeros(len(rows))
        if episode_start is not None:
            self._clock[np.broadcast_to(np.asarray(episode_start, bool), self._clock.shape)] = 0.0
        ell = self.system.lengths[:, None]  # the observation is in rod lengths; Q in metres
        Qe, Qe_dot, Qe_desired = (self.layout.field(rows, f) * ell
                                  for f in ("direction", "rate", "desired_direction"))
        a = np.stack([self.torques(Qe[b], Qe_dot[b], self._clock[b], Qe_desired[b])
                      for b in range(len(rows))])
        self._clock += self.dt
        a = (a / self.torque_max).astype(np.float32)
        return (a[0] if obs.ndim == 1 else a), None


class CycleRun(NamedTuple):
    """What :func:`net_turn` measured (angles in rad; L in kg m²/s, P in kg m/s)."""

    turn: float  # the net rigid turn of the whole shape
    shape_error: float  # max_j |α_j(end) − α_j(start)|
    angular_momentum: float  # max_t |L(t)|, L = Σ m_i (q_i − c) × q̇_i (zero at the start)
    angular_momentum_scale: float  # max_t Σ m_i |q_i − c| |q̇_i|: what |L| is relative to
    linear_momentum: float  # max_t |Σ m_i q̇_i|
    com_drift: float  # max_t |c(t) − c(0)|, m
    saturation: float  # the fraction of control periods with a clipped torque
    peak_torque: float  # max_t max_j |τ_j| the PD asked for before the clip, N m


def _cross(X: Array, Y: Array) -> Array:
    """The planar cross product x_0 y_1 − x_1 y_0 of rows."""
    return X[..., 0] * Y[..., 1] - X[..., 1] * Y[..., 0]


def _at_rest(system: SARSystem, alpha: Array) -> Array:
    """Node positions (n, 2) with the joints at angles α, the other rods along x, CoM at 0."""
    theta = np.zeros(system.n_edges)
    joint = {int(j): (k, int(u)) for k, (j, u) in enumerate(zip(system.joints, _upstream(system),
                                                                 strict=True))}
    for j in system.tree.order[1:] - 1:  # root to leaves: the upstream rod's angle comes first
        if int(j) in joint:
            k, up = joint[int(j)]
            theta[j] = theta[up] + alpha[k]
    Q = np.zeros((system.n_nodes, 2))
    for i in system.tree.order[1:]:
        Q[i] = Q[system.tree.parents[i]] + system.lengths[i - 1] * np.array(
            [np.cos(theta[i - 1]), np.sin(theta[i - 1])])
    return Q - system.masses @ Q / system.total_mass


def orientation_error(system: SARSystem, Q: ArrayLike, Q_target: ArrayLike) -> Array | float:
    """|φ|, the angle of the mass-weighted best rotation (2D Procrustes/Kabsch, as
    :func:`net_turn` measures its turn) that takes the shape ``Q_target`` onto ``Q``, each about
    its centre of mass: φ = atan2(Σ m_i y_i × x_i, Σ m_i y_i · x_i), in [0, π]. Reorient-v0's
    final orientation error is that of the final nodes against the reference's (the start
    shape turned by the target). Q, Q_target (..., n, 2)."""
    phi = np.abs(_signed_turn(system, Q_target, Q))
    return float(phi) if np.ndim(phi) == 0 else phi


def _signed_turn(system: SARSystem, Y: ArrayLike, X: ArrayLike) -> Array | float:
    """φ = atan2(Σ m_i y_i × x_i, Σ m_i y_i · x_i) in (−π, π]: the signed angle of the
    mass-weighted best rotation taking the nodes Y onto X (..., n, 2), each about its centre of
    mass."""
    m = system.masses
    X, Y = (np.asarray(A, dtype=float) for A in (X, Y))
    X = X - np.einsum("i,...id->...d", m, X)[..., None, :] / system.total_mass
    Y = Y - np.einsum("i,...id->...d", m, Y)[..., None, :] / system.total_mass
    return np.arctan2(_cross(Y, X) @ m, np.sum(Y * X, axis=-1) @ m)


def _rollout(system: SARSystem, controller: ShapeCycleController, steps: int, dt: float,
             substeps: int, Qe_desired: Array | None = None):
    """The open loop from rest in ``controller.start`` (closed on the turn to the held reference
    ``Qe_desired`` where it is given and ``feedback`` > 0): per control period k, the PD's
    torques τ before the clip, held (clipped) over ``substeps`` RK4 steps of
    :func:`sar_gym.kernel.integrate` (mode JOINT_TORQUE, no leader force) as the envs do; yields
    (k, Q, Q̇, τ) after the period (Q, Q̇ (n, 2), reused between yields).

    Raises:
        RuntimeError: if the integration fails (the kernel's status message).
    """
    n, ne = system.n_nodes, system.n_edges
    Q, Qdot = _at_rest(system, controller.start)[None].copy(), np.zeros((1, n, 2))
    exo = exogenous(np.zeros((1, 2 * substeps + 1, 2)), n)
    trace = Trace(*(np.zeros((1, 2, n, 2)) for _ in range(3)), np.zeros((1, 2, ne)))
    status = np.zeros(1, dtype=np.int64)
    w = np.zeros((1, ne, 1))
    for k in range(steps):
        tau = controller._pd(system.edge_coordinates(Q[0]), system.edge_coordinates(Qdot[0]),
                             k * dt, Qe_desired)
        w[0, system.joints, 0] = np.clip(tau, -controller.torque_max, controller.torque_max)
        kernel.integrate(system.model, system.model, edge_inputs(JOINT_TORQUE, ne, 2, w=w,
                                                                 batch=(1,)),
                         exo, Q, Qdot, dt / substeps, substeps, substeps, trace, status)
        if status[0] != kernel.OK:
            raise RuntimeError(f"the shape cycle's integration failed at t = {k * dt:.2f} s: "
                               f"{kernel.STATUS_MESSAGES[int(status[0])]}")
        yield k, Q[0], Qdot[0], tau


def net_turn(system: SARSystem, controller: ShapeCycleController, seconds: float,
             dt: float = 0.02, substeps: int = 2) -> CycleRun:
    """Run ``controller``'s open loop on ``system`` from rest in its start shape for ``seconds``
    and measure the turn (the closed loop, ``feedback`` > 0, steers to a task's reference, which
    this run has not; it runs the loop unscaled).

    Each control period holds τ over ``substeps`` RK4 steps of :func:`sar_gym.kernel.integrate`
    (mode JOINT_TORQUE, no leader force), as the envs do. The orientation is the mass-weighted
    best rotation from the start (2D Procrustes/Kabsch): φ = atan2(Σ m_i x⁰_i × x_i,
    Σ m_i x⁰_i · x_i) with x = q − c, unwrapped period by period; it is the rigid turn exactly
    when the shape is back at its start.

    Raises:
        ValueError: on bad timing arguments, or the system not the controller's.
        RuntimeError: if the integration fails (the kernel's status message).
    """
    if system is not controller.system:
        raise ValueError("system must be the controller's system")
    if not (np.isfinite(dt) and dt > 0 and np.isfinite(seconds) and seconds >= 0):
        raise ValueError(f"dt must be > 0 and seconds >= 0, got dt={dt!r}, seconds={seconds!r}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    ne, m = system.n_edges, system.masses
    X0 = _at_rest(system, controller.start)
    Q = X0
    phi = L = L_scale = P = drift = 0.0
    saturated, peak = 0, 0.0
    steps = round(seconds / dt)
    for _, Q, Qdot, tau in _rollout(system, controller, steps, dt, int(substeps)):
        saturated += bool(np.any(np.abs(tau) > controller.torque_max))
        peak = max(peak, float(np.max(np.abs(tau))))
        c = m @ Q / system.total_mass
        X, V = Q - c, Qdot
        step = _signed_turn(system, X0, Q) - phi
        phi += np.angle(np.exp(1j * step))  # unwrapped: the turn may exceed π
        L = max(L, abs(m @ _cross(X, V)))
        L_scale = max(L_scale, m @ (np.linalg.norm(X, axis=1) * np.linalg.norm(V, axis=1)))
        P, drift = max(P, np.linalg.norm(m @ V)), max(drift, np.linalg.norm(c))
    a_end, _ = shape_angles(system, system.edge_coordinates(Q), np.zeros((ne, 2)))
    err = np.angle(np.exp(1j * (a_end - controller.start)))
    return CycleRun(float(phi), float(np.max(np.abs(err))), float(L), float(L_scale), float(P),
                    float(drift), saturated / max(steps, 1), peak)
