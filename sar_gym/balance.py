"""Holding a pinned planar chain at a rest point: a discrete LQR on the linearised graph dynamics,
and the catch that hands a swing-up policy's state to it (issue 22, SwingUp-v0).

A swing-up policy that pumps energy into the pendubot passes near the top but, being a
time-invariant feedback trained on a shaped reward, need not stop there. The classical remedy is
a switch (Spong, "The swing up control problem for the Acrobot", 1995; Åström and Furuta, 2000):
near the upright a linear balance takes over. This module builds that balance from the one
physics kernel:

1. Minimal coordinates of a planar tree held at its root: the rods' angles θ_j and rates ω_j,
   x = (θ, ω). Theorem 1 (:meth:`SARSystem.accelerations`) with the joint couples
   (:meth:`SARSystem.joint_forces`) gives ẍ's rows θ̈_j = (r_j × r̈_j) / ℓ_j², r̈ = D^T Q̈
   (eq. (consensus)); central differences at the reference give ẋ ≈ A_c δx + B_c a.
2. The env holds each action over its period dt, so the discrete plant is the zero-order hold
   [A B; 0 I] = exp([A_c B_c; 0 0] dt).
3. The gain K of the discrete LQR minimises Σ δxᵀ Q δx + aᵀ R a; P solves the discrete
   algebraic Riccati equation, by doubling (no SciPy): a = clip(−K δx, −1, 1).
4. :meth:`UprightBalance.catch`: where the cost-to-go δxᵀ P δx is below ``level`` the LQR's
   action replaces the policy's. The switch is memoryless, a function of the observation, so a
   policy with its catch is still a policy of the observation (it batches, and SB3 can train
   through it: :class:`agents.training.balance.BalanceCatchVecEnv`).

:data:`HELD_LEVEL` and :data:`CATCH_LEVEL` are measured on SwingUp-v0. The clipped LQR brings
back every sampled start with δxᵀ P δx ≤ HELD_LEVEL (``tests/test_balance.py``); from the level
set at 300 only a few. The catch is larger than that: CATCH_LEVEL was chosen on validation
episodes (seeds 900000 onwards) of the two committed SwingUp PPO runs, which were trained
without it. With it they are held in 87% and 83% of those episodes, against 40% and 47% at a
level of 100 and 27% and 10% at 500. Where the LQR loses the arm, its cost-to-go rises past the
level and the policy acts again, so the switch need not be a basin to work.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sar_gym.baselines import ObservationPolicy
from sar_gym.dynamics import SARSystem
from sar_gym.envs.spec import ObsLayout, SARSpec
from sar_gym.wrappers import ObservedActionWrapper

__all__ = ["CATCH_LEVEL", "HELD_LEVEL", "BalanceCatch", "UprightBalance", "discrete_lqr",
           "zero_order_hold"]

Array = NDArray[np.float64]

CATCH_LEVEL = 300.0  # δxᵀ P δx below which the LQR acts, with the default weights (see above)
HELD_LEVEL = 50.0  # ... and below which the clipped LQR alone was seen to hold every start
STATE_WEIGHTS = (10.0, 1.0)  # Q's diagonal per rod: angle (rad⁻²), rate ((rad/s)⁻²)
EFFORT_WEIGHT = 1.0  # R = EFFORT_WEIGHT · I on the action in [−1, 1]
_FD_STEP = 1e-6  # central differences of Theorem 1 (its error is O(step²) ~ 1e-12)


def zero_order_hold(Ac: ArrayLike, Bc: ArrayLike, dt: float) -> tuple[Array, Array]:
    """(A, B) of ẋ = A_c x + B_c u with u held over dt: the exponential of [A_c B_c; 0 0] dt,
    by scaling and squaring a Taylor series (exact to rounding for the small blocks here)."""
    Ac, Bc = np.asarray(Ac, dtype=float), np.asarray(Bc, dtype=float)
    n, m = Bc.shape
    Z = np.zeros((n + m, n + m))
    Z[:n, :n], Z[:n, n:] = Ac * dt, Bc * dt
    s = max(0, int(np.ceil(np.log2(max(np.abs(Z).sum(axis=1).max(), 1e-300)))) + 1)
    Z /= 2.0**s
    E, term = np.eye(n + m), np.eye(n + m)
    for k in range(1, 20):
        term = term @ Z / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E[:n, :n], E[:n, n:]


def discrete_lqr(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, tol: float = 1e-13,
                 max_iter: int = 100) -> tuple[Array, Array]:
    """(K, P) of the discrete LQR: P solves P = Q + AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA, by the
    structure-preserving doubling algorithm (Chu, Fan and Lin, 2005), which converges
    quadratically where iterating the equation itself can crawl; K = (R + BᵀPB)⁻¹ BᵀPA.

    A_0 = A, G_0 = B R⁻¹ Bᵀ, H_0 = Q, W = I + G_k H_k, then A_{k+1} = A_k W⁻¹ A_k,
    G_{k+1} = G_k + A_k W⁻¹ G_k A_kᵀ, H_{k+1} = H_k + A_kᵀ H_k W⁻¹ A_k, and H_k → P.

    Raises:
        ValueError: when it does not settle (the pair (A, B) is not stabilisable).
    """
    A, B, Q, R = (np.asarray(X, dtype=float) for X in (A, B, Q, R))
    Ak, G, H = A.copy(), B @ np.linalg.solve(R, B.T), Q.copy()
    eye = np.eye(len(A))
    with np.errstate(over="ignore", invalid="ignore"):  # an unstabilisable H grows without end
        for _ in range(max_iter):
            W = eye + G @ H
            try:
                WA, WG = np.linalg.solve(W, Ak), np.linalg.solve(W, G)
            except np.linalg.LinAlgError:
                break
            H_next = H + Ak.T @ H @ WA
            G, Ak = G + Ak @ WG @ Ak.T, Ak @ WA
            H_next = (H_next + H_next.T) / 2
            if not np.all(np.isfinite(H_next)):
                break
            done = np.abs(H_next - H).max() <= tol * max(1.0, np.abs(H_next).max())
            H = H_next
            if done:
                return np.linalg.solve(R + B.T @ H @ B, B.T @ H @ A), H
    raise ValueError("the discrete Riccati equation did not settle: the linearised plant "
                     "is not stabilisable with these motors")


class UprightBalance(ObservationPolicy):
    """The discrete LQR about a planar, pinned tree's held reference, acting on observations.

    Args:
        env: a sar_gym env with ``action_mode="joint_torque"``, ``dim=2``, a pinned root and a
            reference that is held still at a rest point (SwingUp-v0's upright).
        state_weights: Q's diagonal per rod, (angle, rate).
        effort_weight: R's diagonal, on the action in [−1, 1].

    Attributes:
        A, B: the discrete plant at the env's dt (x = (θ, ω), the rods' angles and rates).
        K, P: the LQR's gain and cost-to-go.

    Raises:
        ValueError: on another env, or a reference that moves or that gravity does not hold.
    """

    def __init__(self, env: Any, state_weights: tuple[float, float] = STATE_WEIGHTS,
                 effort_weight: float = EFFORT_WEIGHT) -> None:
        base = getattr(env, "unwrapped", env)
        spec = getattr(base, "sar_spec", None)
        if not isinstance(spec, SARSpec):
            raise ValueError(f"expected a sar_gym environment, got {env!r}")
        scenario = getattr(getattr(base, "config", None), "scenario", None)
        system = getattr(scenario, "system", None)
        if spec.action_mode != "joint_torque" or not isinstance(system, SARSystem):
            raise ValueError("UprightBalance needs a joint-torque env (action_mode="
                             f"'joint_torque') with a fixed tree, got {spec.action_mode!r}")
        if system.dim != 2 or system.root != "pinned":
            raise ValueError("UprightBalance holds a planar tree pinned at its root; got "
                             f"dim={system.dim}, root={system.root!r}")
        Rd, Rd_dot, Rd_ddot = (np.asarray(X, dtype=float) for X in scenario.desired(np.zeros(())))
        if np.abs(Rd_dot).max() > 0 or np.abs(Rd_ddot).max() > 0:
            raise ValueError("UprightBalance linearises about a held reference: the task's "
                             "desired shape must not move (Q̇_e,d = Q̈_e,d = 0)")
        self.system = system
        self.n_edges = system.n_edges
        self.lengths = np.array(system.lengths, dtype=float)
        self.layout: ObsLayout = spec.obs
        self.observation_size = spec.obs.size
        self.torque_max = float(spec.u_max)
        self.dt = float(spec.dt)
        self._motors = np.array([list(system.joints).index(int(j)) for j in spec.actuated_rods])
        self.reference = np.arctan2(Rd[:, 1], Rd[:, 0])
        x0 = np.r_[self.reference, np.zeros(self.n_edges)]
        if np.abs(self.dynamics(x0, np.zeros(len(self._motors)))).max() > 1e-9:
            raise ValueError("UprightBalance needs a rest point: gravity moves the task's "
                             "reference shape (θ̈ ≠ 0 there with no torque)")
        self.A, self.B = zero_order_hold(*self.linearization(x0), self.dt)
        w_angle, w_rate = (float(w) for w in state_weights)
        Q = np.diag(np.r_[np.full(self.n_edges, w_angle), np.full(self.n_edges, w_rate)])
        R = float(effort_weight) * np.eye(len(self._motors))
        self.K, self.P = discrete_lqr(self.A, self.B, Q, R)

    # -- minimal coordinates ---------------------------------------------------------------------
    def dynamics(self, x: ArrayLike, a: ArrayLike) -> Array:
        """ẋ = (ω, θ̈) at x = (θ, ω) under the action a (torque_max · a at the motors), from
        Theorem 1 with the joint couples."""
        x, m = np.asarray(x, dtype=float), self.n_edges
        theta, omega = x[:m], x[m:]
        u = np.stack([np.cos(theta), np.sin(theta)], axis=1)
        n_hat = np.stack([-u[:, 1], u[:, 0]], axis=1)
        tree = self.system.tree
        Qe = self.lengths[:, None] * u
        Q = tree.nodes_from_edges(Qe)
        Qdot = tree.nodes_from_edges((self.lengths * omega)[:, None] * n_hat)
        tau = np.zeros(self.system.joint_torque_shape)
        tau[self._motors] = self.torque_max * np.asarray(a, dtype=float)
        Qddot, _ = self.system.accelerations(Q, Qdot, self.system.joint_forces(Q, tau))
        R_ddot = tree.edge_coordinates(Qddot)
        theta_ddot = (Qe[:, 0] * R_ddot[:, 1] - Qe[:, 1] * R_ddot[:, 0]) / self.lengths**2
        return np.r_[omega, theta_ddot]

    def linearization(self, x0: ArrayLike) -> tuple[Array, Array]:
        """(A_c, B_c): central differences of :meth:`dynamics` at (x0, a = 0)."""
        x0, k = np.asarray(x0, dtype=float), len(self._motors)
        h = _FD_STEP
        Ac = np.column_stack([(self.dynamics(x0 + h * e, np.zeros(k))
                               - self.dynamics(x0 - h * e, np.zeros(k))) / (2 * h)
                              for e in np.eye(len(x0))])
        Bc = np.column_stack([(self.dynamics(x0, h * e) - self.dynamics(x0, -h * e)) / (2 * h)
                              for e in np.eye(k)])
        return Ac, Bc

    # -- observation level -----------------------------------------------------------------------
    def deviation(self, obs: ArrayLike) -> Array:
        """δx (B, 2(n−1)): each rod's angle from its desired one, wrapped to [−π, π), and its
        rate minus the desired rate, from observations (B, size)."""
        o = self.layout.rods(np.asarray(obs, dtype=float).reshape(-1, self.observation_size))
        u, v = o[..., self.layout.slice("direction")], o[..., self.layout.slice("rate")]
        ud = o[..., self.layout.slice("desired_direction")]
        vd = o[..., self.layout.slice("desired_rate")]
        angle = np.arctan2(u[..., 1], u[..., 0]) - np.arctan2(ud[..., 1], ud[..., 0])
        angle = (angle + np.pi) % (2 * np.pi) - np.pi
        # ṙ/ℓ = ω n̂ on a unit direction: ω = u × (ṙ/ℓ)
        rate = (u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
                - (ud[..., 0] * vd[..., 1] - ud[..., 1] * vd[..., 0]))
        return np.concatenate([angle, rate], axis=-1)

    def value(self, obs: ArrayLike) -> Array:
        """The LQR's cost-to-go δxᵀ P δx (B,) of each observation."""
        return self._value(self.deviation(obs))

    def actions(self, obs: ArrayLike) -> NDArray[np.float32]:
        """clip(−K δx, −1, 1) (B, number of motors)."""
        return self._actions(self.deviation(obs))

    def _value(self, d: Array) -> Array:
        return np.einsum("bi,ij,bj->b", d, self.P, d)

    def _actions(self, d: Array) -> NDArray[np.float32]:
        return np.clip(-d @ self.K.T, -1.0, 1.0).astype(np.float32)

    def catch(self, obs: ArrayLike, actions: ArrayLike, level: float = CATCH_LEVEL
              ) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
        """(the actions to apply, which rows the LQR caught): the LQR's where δxᵀ P δx < level,
        ``actions`` elsewhere; one observation or a batch (with actions of the same batch)."""
        obs = np.asarray(obs, dtype=float)
        a = np.asarray(actions, dtype=np.float32)
        rows = a.reshape(-1, len(self._motors))
        d = self.deviation(obs)  # once per call: the switch and the LQR's action share it
        caught = self._value(d) < level
        out = np.where(caught[:, None], self._actions(d), rows).astype(np.float32)
        return out.reshape(a.shape), (caught[0] if obs.ndim == 1 else caught)


class BalanceCatch(ObservedActionWrapper):
    """A single env whose actions the LQR replaces near the reference
    (:meth:`UprightBalance.catch`); ``info["balance_caught"]`` says whether it did this step.

    Args:
        env: as :class:`UprightBalance`'s.
        level: the cost-to-go below which the LQR acts (> 0).
        state_weights, effort_weight: the LQR's weights.
    """

    def __init__(self, env: gym.Env, level: float = CATCH_LEVEL,
                 state_weights: tuple[float, float] = STATE_WEIGHTS,
                 effort_weight: float = EFFORT_WEIGHT) -> None:
        if not (np.isfinite(level) and level > 0):
            raise ValueError(f"the catch level must be finite and > 0, got {level!r}")
        super().__init__(env)
        self.balance = UprightBalance(env, state_weights, effort_weight)
        self.level = float(level)

    def act(self, obs: NDArray, action: NDArray) -> tuple[NDArray, dict[str, Any]]:
        a, caught = self.balance.catch(obs, action, self.level)
        return a, {"balance_caught": bool(caught)}
