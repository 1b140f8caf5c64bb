"""The paper's decentralized controller as a policy: :class:`DecentralizedController`.

It reads each rod's own row of the observation (its direction, rate, and the desired direction,
rate and acceleration), applies eq. (proposed_future_control),
u_j = P_j(−k_c e_c,j − k_v e_v,j + r̈_ej,d), through the kernel's own edge law, and expresses u_j
as the env's action. It is a pure function of the observation, held over each control period
(a zero-order hold of the paper's continuous-time law).

:class:`SafetyFilter` (issue 20; it lives in :mod:`sar_gym.safety_filter`, imported on first use
here, as it needs the [safety] extra, qpsolvers) is the analytic *safe* baseline: this law, or
any policy, behind a CBF-QP that keeps the rods and the obstacles apart.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from sar_gym import kernel
from sar_gym.envs.spec import SARSpec
from sar_gym.model import LAW, edge_inputs

if TYPE_CHECKING:
    from sar_gym.safety_filter import SafetyFilter

__all__ = ["LAW_FIELDS", "DecentralizedController", "ObservationPolicy", "SafetyFilter",
           "analytic_controller", "law_edge_inputs"]


# The observation fields the paper's law reads, in the order of law_edge_inputs' arguments.
LAW_FIELDS = ("direction", "rate", "desired_direction", "desired_rate", "desired_acceleration")


def law_edge_inputs(Qe: NDArray, Qe_dot: NDArray, Rd: NDArray, Rd_dot: NDArray,
                    Rd_ddot: NDArray, kc: NDArray, kv: NDArray, lengths: NDArray) -> NDArray:
    """U (B, n-1, d) of eq. (proposed_future_control), u_j = P_j(−k_c e_c,j − k_v e_v,j +
    r̈_ej,d), by the kernel's own edge law (LAW mode), for a batch of edge states (B, n-1, d)
    and per-rod gains and lengths (n-1,)."""
    B, ne, d = np.shape(Qe)
    inputs = edge_inputs(LAW, ne, d, kc=np.broadcast_to(kc, (B, ne)),
                         kv=np.broadcast_to(kv, (B, ne)), Rd=Rd[:, None],
                         Rd_dot=Rd_dot[:, None], Rd_ddot=Rd_ddot[:, None], batch=(B,))
    U = np.empty((B, ne, d))
    kernel.edge_inputs(inputs, Qe, Qe_dot, lengths, U)
    return U


class ObservationPolicy:
    """A policy that is a pure function of the observation, ``actions(obs)`` (B, size) ->
    (B, action size), with SB3's ``predict``: the analytic laws' shared face."""

    observation_size: int
    n_edges: int

    def actions(self, obs: NDArray) -> NDArray[np.float32]:
        raise NotImplementedError

    def _gain(self, name: str, k: Any) -> NDArray:
        """A gain k_c or k_v, one per rod, from a scalar or a (n-1,) array; ValueError else."""
        try:
            g = np.broadcast_to(np.asarray(k, dtype=float), (self.n_edges,)).copy()
        except ValueError:
            raise ValueError(f"{name} must be a scalar or have shape ({self.n_edges},), "
                             f"got {k!r}") from None
        if not np.all(np.isfinite(g)):
            raise ValueError(f"{name} must be finite, got {k!r}")
        return g

    def predict(self, observation: NDArray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], None]:
        """SB3's policy interface: ``(actions, None)`` for one observation or a batch.

        Raises:
            ValueError: on an observation of the wrong shape, or not finite.
        """
        obs = np.asarray(observation)
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.observation_size:
            raise ValueError(f"observation must have shape ({self.observation_size},) or "
                             f"(B, {self.observation_size}), got {obs.shape}")
        if not np.all(np.isfinite(obs)):
            raise ValueError("observation must be finite")
        a = self.actions(obs)
        return (a[0] if obs.ndim == 1 else a), None


class DecentralizedController(ObservationPolicy):
    """Section IV's leader-follower law as a stable-baselines3-style policy.

    Args:
        env: a sar_gym env (single or vector, wrapped or not; or its ``SARSpec``), used only for
            its constants: the rod lengths, ``u_max``, the action mode and the scenario's gains.
            When the observation carries the tree (``observe_tree``, as on per-episode trees),
            each rod's ℓ_j is read from it instead (ℓ_j = action_scale · u_max).
        kc, kv: the gains k_c and k_v (scalars or one per rod); the scenario's (the paper's 10 and
            10 on TwoLink and FiveLink) by default.

    ``predict(obs)`` works on one observation or a batch and returns ``(actions, None)``, so it can
    stand in for a model in ``stable_baselines3.common.evaluation.evaluate_policy``.
    """

    def __init__(self, env: Any, kc: float | NDArray | None = None,
                 kv: float | NDArray | None = None) -> None:
        spec = env if isinstance(env, SARSpec) else getattr(
            getattr(env, "unwrapped", env), "sar_spec", None)
        if spec is None:
            raise ValueError(f"expected a sar_gym environment, got {env!r}")
        if spec.action_mode == "joint_torque":
            raise ValueError("DecentralizedController drives the rods' thrust; with "
                             "action_mode='joint_torque' use sar_gym.torque_control's "
                             "TorqueMappedController or ComputedTorqueController")
        self.spec: SARSpec = spec
        self.lengths = np.array(spec.lengths)
        self.n_edges = spec.n_edges
        self.u_max = spec.u_max
        self.projected = spec.action_mode == "projected"
        self.kc = self._gain("kc", spec.kc if kc is None else kc)
        self.kv = self._gain("kv", spec.kv if kv is None else kv)
        self.observation_size = spec.obs.size

    def edge_inputs(self, obs: NDArray) -> NDArray:
        """U, (B, n-1, d), from a batch of observations (B, obs size)."""
        layout = self.spec.obs
        o = layout.rods(np.asarray(obs, dtype=float).reshape(-1, layout.size))
        # The law is linear in the lengths (P_j depends on r_ej's direction only): with the
        # tree's fields, apply it per unit length and scale each rod's u_j by its own ℓ_j.
        ell = self.lengths[:, None] if not layout.tree else 1.0
        lengths = self.lengths if not layout.tree else np.ones(self.n_edges)
        U = law_edge_inputs(*(np.ascontiguousarray(o[..., layout.slice(name)] * ell)
                              for name in LAW_FIELDS), self.kc, self.kv, lengths)
        if layout.tree:
            U *= o[..., layout.slice("action_scale")] * self.u_max  # ℓ_j of this episode
        return U

    def actions(self, obs: NDArray) -> NDArray[np.float32]:
        """The env action that applies U: u_j · n̂_j / u_max (tangential in the plane), its
        components on the rod's frame (b_j, r̂_j × b_j) / u_max (tangential in space), or
        u_j / u_max (projected; the env projects again, which changes nothing), clipped to
        [-1, 1]."""
        U = self.edge_inputs(obs)
        if self.projected:
            a = U.reshape(U.shape[0], -1)
        else:
            rows = np.asarray(obs, dtype=float).reshape(-1, self.observation_size)
            if self.spec.dim == 2:
                direction = self.spec.obs.field(rows, "direction")
                n_hat = np.stack([-direction[..., 1], direction[..., 0]], axis=-1)  # r̂_j, +90°
                a = np.sum(U * n_hat, axis=-1)
            else:
                a = self.spec.obs.frame_components(rows, U)
        return np.clip(a / self.u_max, -1.0, 1.0).astype(np.float32)


def analytic_controller(env: Any, kc: float | NDArray | None = None,
                        kv: float | NDArray | None = None) -> Any:
    """The paper's law as a policy for ``env``'s actuation: :class:`DecentralizedController` on
    the rods' thrust, and on joint torques (``action_mode="joint_torque"``, issue 22)
    :class:`~sar_gym.torque_control.TorqueMappedController`, the law's forces projected onto
    what the motors can produce; ``kc``, ``kv`` default to the scenario's gains."""
    spec = env if isinstance(env, SARSpec) else getattr(getattr(env, "unwrapped", env),
                                                        "sar_spec", None)
    if spec is not None and spec.action_mode == "joint_torque":
        from sar_gym.torque_control import TorqueMappedController

        return TorqueMappedController(env, kc=kc, kv=kv)
    return DecentralizedController(env, kc=kc, kv=kv)


def __getattr__(name: str) -> Any:
    """``SafetyFilter`` on first use (:mod:`sar_gym.safety_filter` needs qpsolvers, the [safety]
    extra, which the rest of this module does not)."""
    if name == "SafetyFilter":
        from sar_gym.safety_filter import SafetyFilter

        return SafetyFilter
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
