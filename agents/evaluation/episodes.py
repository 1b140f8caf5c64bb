"""Episodes of one policy on the raw env, and their per-episode metrics.

One episode per sub-env of a batched vector env, sub-env i seeded ``seed + i``. Per episode:

| metric | definition |
|---|---|
| ``return`` | sum of rewards |
| ``rms_edge_error`` | sqrt(mean over samples, t = 0 .. T, and rods of ‖r_ej − r_ej,d‖²), m |
| ``final_edge_error`` | sqrt(mean over rods of ‖r_ej − r_ej,d‖²) at the last step, m |
| ``effort`` | mean over steps and rods j of ‖u_j‖, the edge input the policy chose, m/s² |
| ``peak_lambda`` | max over steps and rods of |λ_j|, N/m (the rod forces are λ_j ℓ_j) |
| ``success`` | 1: full length, and every rod's last-second RMS error < SUCCESS_FRACTION·ℓ_j |
| ``cost`` | episode cost: the sum over steps of ``info["cost"]`` (Safety-Gymnasium's) |
| ``min_clearance`` | the smallest ``info["min_clearance"]`` of the episode, reset included, m |

``cost`` and ``min_clearance`` are there only when the env checks collisions (``collisions`` not
``"off"``: its ``info`` has ``cost``, issue 20); with collisions off the metrics are as before.
``info["cost"]`` is 1 for a control period in which any clearance was negative at any RK4
substep, so the episode cost counts the periods spent in contact, and the **collision rate**
(:func:`collision_rate`) is the fraction of episodes with an episode cost > 0.

``effort`` is read from the action, not from the applied forces (which include the leader's
feed-forward and gravity compensation): with a = clip(action, −1, 1) and u_max the env's
edge-input scale (``sar_spec.u_max``), ‖u_j‖ = u_max ‖a_j‖ for tangential actions (|a_j| in
the plane; in space a_j's two numbers are on an orthonormal basis of the plane ⊥ r_ej) and
‖P_j u_max a_j‖ for projected ones, P_j = I − r̂_j r̂_jᵀ with r̂_j the rod's direction in the
observation the policy acted on. On joint torques (``action_mode="joint_torque"``, issue 22)
it is the mean over steps and motors of ‖τ_j‖ = torque_max ‖a_j‖ (N m; ``sar_spec.u_max`` is
torque_max there, and in space a_j's two numbers are on an orthonormal pair ⊥ r_j). An action
delay does not change it (it is what was chosen).

``success``'s "last second" is the last round(1 / dt) samples of the episode (50 at
dt = 0.02 s): a rod that merely crosses its target at the final step does not count, and one that
holds it within 5% of its length through the last second does.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import SyncVectorEnv
from numpy.typing import NDArray

import sar_gym  # noqa: F401  (registers the envs)
from sar_gym.envs import TORQUE_IDS, SARVectorEnv
from sar_gym.envs.spec import SARSpec

SUCCESS_FRACTION = 0.05
SUCCESS_SECONDS = 1.0
METRICS = ("return", "rms_edge_error", "final_edge_error", "effort", "peak_lambda", "success")
COST_METRICS = ("cost", "min_clearance")  # with collisions on only
SCORE = "rms_edge_error"  # what a study scores, everywhere but on TORQUE_IDS
TORQUE_SCORE = "final_edge_error"  # on issue 22's joint-torque ids: where the episode ends


def score_metric(env_id: str) -> str:
    """The metric that scores ``env_id`` (the study's, :mod:`agents.studies.aggregate`; the
    closing comparison of train.py): :data:`TORQUE_SCORE`, the final edge error, on the
    joint-torque ids (:data:`sar_gym.envs.TORQUE_IDS`: SwingUp's final upright error,
    Reorient's final orientation-and-shape error; tasks judged by where they end), else
    :data:`SCORE`, the RMS edge error. Both lower is better, in m."""
    return TORQUE_SCORE if env_id in TORQUE_IDS else SCORE


@dataclass
class Episodes:
    """Per-episode metrics of one policy (arrays of length ``episodes``), and episode 0 traced:
    ``t``, ``Qe`` and ``Qe_desired`` (the edge vectors r_ej and r_ej,d, (T, n-1, d), m)."""

    metrics: dict[str, NDArray]
    trace: dict[str, NDArray] = field(default_factory=dict)


def make_eval_env(env_id: str, episodes: int, env_kwargs: dict[str, Any] | None = None
                  ) -> SARVectorEnv:
    """The raw (un-normalised, un-wrapped) batch of evaluation episodes."""
    env = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="vector_entry_point",
                       **(env_kwargs or {}))
    return env.unwrapped


class SingleEnvs(SyncVectorEnv):
    """``num_envs`` single envs of ``env_id`` stepped together (gymnasium's ``SyncVectorEnv``,
    ``NEXT_STEP`` autoreset as the native vector env's), with the attributes
    :func:`run_episodes` reads from the native vector env: the same episodes, one single env
    per sub-env, for the policies that act through their env's state."""

    def __init__(self, env_id: str, num_envs: int, env_kwargs: dict[str, Any] | None = None
                 ) -> None:
        make = partial(gym.make, env_id, disable_env_checker=True, **(env_kwargs or {}))
        super().__init__([make] * num_envs)

    @property
    def sar_spec(self) -> SARSpec:
        return self.envs[0].unwrapped.sar_spec

    @property
    def lengths(self) -> NDArray[np.float64]:
        """Every sub-env's rod lengths ℓ_j this episode, (num_envs, n-1)."""
        return np.stack([np.asarray(e.unwrapped.system.lengths, dtype=float) for e in self.envs])


class BoundBatch:
    """One bound policy per sub-env of a :class:`SingleEnvs`: row b of a batch of observations
    is acted on by policy b (each reads its own env's state)."""

    def __init__(self, policies: list[Any]) -> None:
        self.policies = policies

    def predict(self, observation: NDArray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], None]:
        obs = np.asarray(observation)
        if obs.ndim != 2 or obs.shape[0] != len(self.policies):
            raise ValueError(f"expected a batch of {len(self.policies)} observations, got shape "
                             f"{obs.shape}")
        rows = [np.asarray(p.predict(o, deterministic=deterministic)[0], dtype=np.float32)
                for p, o in zip(self.policies, obs, strict=True)]
        return np.stack(rows), None


def bind_policy(env: Any, policy: Any) -> tuple[Any, Any, bool]:
    """(the env to run, the policy to run on it, whether that env is new): ``env`` and
    ``policy`` as they are, unless the policy acts through its env's state
    (``acts_through_env``): then a :class:`SingleEnvs` of the same task and size (from
    ``env.spec``, or ``env`` itself if it is one) and a :class:`BoundBatch` of
    ``policy.bind(e)`` for each of its envs."""
    if not getattr(policy, "acts_through_env", False):
        return env, policy, False
    made = not isinstance(env, SingleEnvs)
    if made:
        spec = getattr(env, "spec", None)
        if spec is None:
            raise ValueError(f"{policy!r} acts through its env's state; the env it should run "
                             f"on has no spec to make single envs from: {env!r}")
        kwargs = {k: v for k, v in spec.kwargs.items()
                  if k not in ("num_envs", "vectorization_mode")}
        env = SingleEnvs(spec.id, env.num_envs, kwargs)
    return env, BoundBatch([policy.bind(e) for e in env.envs]), made


def action_effort(spec: SARSpec, obs: NDArray, actions: NDArray) -> NDArray[np.float64]:
    """Mean over rods of ‖u_j‖ (m/s²), on joint torques over motors of ‖τ_j‖ (N m), for a batch
    of actions (B, action size) chosen on the observations ``obs`` (B, obs size); see the module
    docstring."""
    B = np.shape(obs)[0]
    if spec.action_mode == "joint_torque":  # a row per motor, not per rod: ‖τ_j‖, N m
        a = np.clip(np.asarray(actions, dtype=float).reshape(B, len(spec.actuated_rods), -1),
                    -1.0, 1.0)
        return np.linalg.norm(spec.u_max * a, axis=-1).mean(axis=1)
    a = np.clip(np.asarray(actions, dtype=float).reshape(B, spec.n_edges, -1), -1.0, 1.0)
    w = spec.u_max * a
    if spec.action_mode == "tangential":  # on an orthonormal basis of the plane ⊥ r_ej
        if w.shape[-1] == 1:
            return np.abs(w[..., 0]).mean(axis=1)
        return np.linalg.norm(w, axis=-1).mean(axis=1)
    r = np.asarray(spec.obs.field(np.asarray(obs, dtype=float), "direction"))  # (B, n-1, d)
    norm = np.linalg.norm(r, axis=-1, keepdims=True)
    r = np.divide(r, norm, out=np.zeros_like(r), where=norm > 0)
    u = w - np.sum(w * r, axis=-1, keepdims=True) * r
    return np.linalg.norm(u, axis=-1).mean(axis=1)


def has_cost(info: dict[str, Any]) -> bool:
    """Whether an env's ``info`` carries the collision cost (its ``collisions`` is not off)."""
    return "cost" in info


def collision_rate(cost: NDArray) -> float:
    """The fraction of episodes whose episode cost (:data:`COST_METRICS`' ``cost``) is > 0."""
    cost = np.asarray(cost, dtype=float)
    if cost.size == 0:
        raise ValueError("collision_rate needs at least one episode cost, got none")
    return float(np.mean(cost > 0))


def success_window(spec: SARSpec) -> int:
    """The samples of the success window: round(SUCCESS_SECONDS / dt), at most the episode's."""
    return max(1, min(round(SUCCESS_SECONDS / spec.dt), spec.max_episode_steps + 1))


def run_episodes(env: SARVectorEnv, policy: Any, seed: int) -> Episodes:
    """Run one episode per sub-env of ``env`` (seeded seed + i) under ``policy`` (one that acts
    through its env's state on single envs of the same episodes, :func:`bind_policy`)."""
    env, policy, made = bind_policy(env, policy)
    try:
        return _run_episodes(env, policy, seed)
    finally:
        if made:
            env.close()


def takes_episode_start(policy: Any) -> bool:
    """Whether ``policy.predict`` has SB3's ``episode_start`` (a bare ``predict(obs,
    deterministic)`` of a user's policy has not, and is called without it)."""
    try:
        params = inspect.signature(policy.predict).parameters
    except (TypeError, ValueError):
        return False
    return "episode_start" in params or any(p.kind is p.VAR_KEYWORD for p in params.values())


def _run_episodes(env: Any, policy: Any, seed: int) -> Episodes:
    spec = env.unwrapped.sar_spec
    B = env.num_envs
    obs, info = env.reset(seed=seed)
    ell = env.unwrapped.lengths  # (B, n-1): this episode's, which differ when the tree varies
    alive = np.ones(B, dtype=bool)
    ret = np.zeros(B)
    sq = info["edge_error"] ** 2
    sq_sum, samples = sq.mean(axis=1), np.ones(B)
    effort, steps = np.zeros(B), np.zeros(B)
    peak = np.zeros(B)
    final = np.sqrt(sq.mean(axis=1))
    K = success_window(spec)
    window = np.zeros((K, B, spec.n_edges))  # a ring of the last K per-rod squared errors
    window[0] = sq
    trace: dict[str, list] = {"t": [], "Qe": [], "Qe_desired": []}
    costed = has_cost(info)
    if costed:  # the episode cost counts the steps' periods; the reset's state is free
        cost, clearance = np.zeros(B), np.array(info["min_clearance"], dtype=float)

    def record(obs: NDArray, t: float) -> None:
        trace["t"].append(t)
        trace["Qe"].append(spec.obs.field(obs, "direction") * ell[0, :, None])
        trace["Qe_desired"].append(spec.obs.field(obs, "desired_direction") * ell[0, :, None])

    record(obs[0], info["t"][0])
    # SB3's episode_start, for the policies that take it: one with a clock restarts it
    starts = {"episode_start": np.ones(B, dtype=bool)} if takes_episode_start(policy) else {}
    for k in range(1, spec.max_episode_steps + 1):
        actions, _ = policy.predict(obs, deterministic=True, **starts)
        if starts:
            starts = {"episode_start": np.zeros(B, dtype=bool)}
        chosen = action_effort(spec, obs, actions)
        obs, reward, terminated, truncated, info = env.step(actions)
        live = alive.copy()
        ret[live] += reward[live]
        err = info["edge_error"]
        sq_sum[live] += (err[live] ** 2).mean(axis=1)
        samples[live] += 1
        effort[live] += chosen[live]
        steps[live] += 1
        peak[live] = np.maximum(peak[live], np.abs(info["multipliers"][live]).max(axis=1))
        final[live] = np.sqrt((err[live] ** 2).mean(axis=1))
        window[k % K, live] = err[live] ** 2
        if costed:
            cost[live] += info["cost"][live]
            clearance[live] = np.minimum(clearance[live], info["min_clearance"][live])
        if alive[0]:
            record(obs[0], info["t"][0])
        alive &= ~(terminated | truncated)
        if not alive.any():
            break
    # A sub-env that ran the full length was live at every step, so the ring holds its last K.
    held = np.all(np.sqrt(window.mean(axis=0)) < SUCCESS_FRACTION * ell, axis=1)
    success = held & (steps == spec.max_episode_steps)  # a failed episode is no success
    metrics = {"return": ret, "rms_edge_error": np.sqrt(sq_sum / samples),
               "final_edge_error": final, "effort": effort / np.maximum(steps, 1),
               "peak_lambda": peak, "success": success.astype(float)}
    if costed:
        metrics.update(cost=cost, min_clearance=clearance)
    return Episodes(metrics, {k: np.asarray(v) for k, v in trace.items()})
