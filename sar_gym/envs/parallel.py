"""One agent per rod: the PettingZoo face of a sar_gym env, :class:`SARParallelEnv`.

The paper's controller is decentralized (Section IV): rod j's input u_j needs only rod j's own
state and its upstream node's. This face gives each rod to an agent with exactly that
information, over the single env's compiled step (it wraps a :class:`~sar_gym.envs.SAREnv`, so
there is no second copy of anything and its transitions are the single env's, bit for bit).

| | per agent ``rod_j`` (j = 1 … n-1, the paper's edge numbering) |
|---|---|
| observation | rod j's row of the env's observation, then its upstream rod's row (zeros at |
| | the leader): 2 × 10 numbers in the plane (2 × 12 with ``observe_tree``), 2 × 18 in |
| | space with tangential inputs (2 × 15 projected) |
| action | rod j's entries of the env's action: u_j = u_max a_j n̂_j (1 number, tangential in |
| | the plane; 2 on the rod's frame in space) or u_max P_j a_j (d numbers, projected); with |
| | ``action_mode="joint_torque"`` the motor at rod j's tail, d − 1 numbers (a rod without |
| | one, unactuated or a free root's first rod, must send zeros: anything else raises) |
| reward | ``"team"``: the env's reward, the same for every rod; ``"local"``: rod j's own |
| | terms −(w_c ‖e_c,j‖²/ℓ_j² + w_v ‖e_v,j‖²/ℓ_j² + w_u ‖a_j‖²), whose mean is the team's |
| termination | every agent together, when the system fails (reason in each info) |
| truncation | every agent together, after the env's ``max_episode_steps`` |
| ``state()`` | the env's whole observation, for a centralized critic (``state_space``) |

Every agent is present for the whole episode: the rods neither die nor join, so SuperSuit's
``pettingzoo_env_to_vec_env_v1`` needs no ``black_death``. Once the episode has ended, ``step``
raises ``gymnasium.error.ResetNeeded`` saying why, as the single env does; seeds and actions
follow the single env's rules (an action keeps its dtype: float64 is not rounded to float32).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from sar_gym.envs.sar_env import SAREnv

__all__ = ["REWARDS", "SARParallelEnv", "parallel_env"]

REWARDS = ("team", "local")
TRACKING_TERM, VELOCITY_TERM, EFFORT_TERM = range(3)  # columns of the step's rod_terms


class SARParallelEnv(ParallelEnv):
    """A sar_gym task with one agent per rod; see the module docstring for the table.

    Args:
        env: the single env it drives (built by :func:`parallel_env`).
        reward: ``"team"`` (default) or ``"local"``.
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "sar_gym_parallel_v0", "is_parallelizable": True,
                                "render_modes": ["human", "rgb_array"], "render_fps": 50}

    def __init__(self, env: SAREnv, reward: str = "team") -> None:
        if not isinstance(env, SAREnv):
            raise ValueError(f"expected a sar_gym SAREnv, got {env!r}")
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {reward!r}")
        self.env = env
        self.reward = reward
        self.render_mode = env.render_mode
        self.metadata = {**self.metadata, "render_fps": env.metadata["render_fps"]}
        spec = env.sar_spec
        self.sar_spec = spec
        n_edges, self._per_rod = spec.n_edges, spec.obs.per_rod
        self.possible_agents = [f"rod_{j + 1}" for j in range(n_edges)]
        self.agents: list[str] = []
        low = env.observation_space.low[:self._per_rod]
        high = env.observation_space.high[:self._per_rod]
        self._obs_space = spaces.Box(np.r_[low, low], np.r_[high, high], dtype=np.float32)
        torques = spec.action_mode == "joint_torque"
        k = spec.dim - 1 if torques else spec.action_shape[0] // n_edges
        # joint torques: the env takes the rows of the rods with a motor; the others must be 0
        self._motors = np.array(spec.actuated_rods if torques else range(n_edges), dtype=np.intp)
        self._no_motor = np.setdiff1d(np.arange(n_edges), self._motors)
        self._act_space = spaces.Box(-1.0, 1.0, (k,), dtype=np.float32)
        # float64, the dtype the single env's action buffer holds: an action reaches the step as
        # it would through the single env (a float64 action is not rounded to float32, and 1e300
        # is clipped, not made inf)
        self._actions = np.zeros((n_edges, k), dtype=np.float64)
        self.state_space = env.observation_space
        w = env.config
        self._weights = np.array([w.w_tracking, w.w_velocity, w.w_effort])
        self._upstream = np.zeros(n_edges, dtype=np.intp)

    # The same space object every call, as the API test requires (and action seeding needs).
    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_space

    # -- what each agent sees ------------------------------------------------------------------
    def _observations(self, obs: NDArray[np.float32]) -> dict[str, NDArray[np.float32]]:
        rows = obs.reshape(len(self.possible_agents), self._per_rod)
        padded = np.vstack([np.zeros((1, self._per_rod), dtype=np.float32), rows])
        both = np.concatenate([rows, padded[self._upstream]], axis=1)  # row 0 of padded: none
        return {a: both[j] for j, a in enumerate(self.possible_agents)}

    def _infos(self, info: dict[str, Any]) -> dict[str, dict[str, Any]]:
        common = {"t": info["t"]}
        if "termination_reason" in info:
            common["termination_reason"] = info["termination_reason"]
        err = info["edge_error"]
        if "cost" not in info:
            return {a: {**common, "edge_error": float(err[j])}
                    for j, a in enumerate(self.possible_agents)}
        # collisions on: each rod's own cost (1.0 if it touched a rod or an obstacle at a
        # substep of the period), the team's smallest clearance and contacts
        common["min_clearance"] = info["min_clearance"]
        common["collisions"] = info["collisions"]
        rod_cost = self.env._batch.contacts.rod_cost[0]
        return {a: {**common, "edge_error": float(err[j]), "cost": float(rod_cost[j])}
                for j, a in enumerate(self.possible_agents)}

    def _rewards(self, team: float) -> dict[str, float]:
        if self.reward == "team":
            return dict.fromkeys(self.possible_agents, team)
        local = -(self.env._batch.out.rod_terms[0] @ self._weights)
        return {a: float(local[j]) for j, a in enumerate(self.possible_agents)}

    # -- PettingZoo's Parallel API -------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, NDArray[np.float32]], dict[str, dict[str, Any]]]:
        """Start an episode (the single env's reset: same seed, same start and tree; ``seed``
        None or an integer >= 0, a Python int or a numpy integer, not a bool)."""
        obs, info = self.env.reset(seed=seed, options=options)
        # edge j = (parents[j+1], j+1) hangs from rod parents[j+1] (0: the leader)
        self._upstream = np.asarray(self.env.system.tree.parents[1:], dtype=np.intp)
        self.agents = list(self.possible_agents)
        return self._observations(obs), self._infos(info)

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Apply every live rod's action at once and advance one control period. Actions keep
        their dtype up to the step, as on the single env (float64 ones are not rounded to
        float32; entries outside [-1, 1] are clipped).

        Raises:
            gymnasium.error.ResetNeeded: before the first reset, or once the episode has ended,
                as the single env: the message says why it ended (terminated, with its
                termination reason, or truncated) and to call reset().
            ValueError: if ``actions`` is not a dict, a live agent has no action, an unknown
                agent is named, or an action has the wrong shape or is not finite (nothing is
                changed then).
        """
        env = self.env
        if not env._reset_done or env._ended is not None:
            env._refuse_step()  # the single env's ResetNeeded, with why the episode ended
        if not self.agents:  # its single env was reset or placed directly, not through here
            raise gym.error.ResetNeeded("call reset() of this parallel env before step()")
        if not isinstance(actions, Mapping):
            raise ValueError(f"actions must be a dict {{agent: action}} with one action per agent "
                             f"{self.agents}, got {actions!r}")
        missing = [a for a in self.agents if a not in actions]
        unknown = [a for a in actions if a not in self.possible_agents]
        if missing or unknown:
            raise ValueError(f"expected one action per agent {self.agents}; missing {missing}, "
                             f"unknown {unknown}")
        k = self._act_space.shape[0]
        for j, a in enumerate(self.possible_agents):
            act = np.asarray(actions[a])
            if act.shape != (k,) or act.dtype.kind not in "iuf":
                raise ValueError(f"the action of {a} must be {k} real numbers, got {act!r}")
            self._actions[j] = act
        idle = self._actions[self._no_motor]
        if np.any(idle != 0.0):
            rods = [self.possible_agents[j] for j in self._no_motor]
            raise ValueError(f"{rods} have no motor at their tail (action_mode='joint_torque'; "
                             f"motors at rods {self.sar_spec.actuated_rods}): their actions must "
                             f"be zeros, got {idle.tolist()}")
        obs, team, terminated, truncated, info = self.env.step(
            self._actions[self._motors].reshape(-1))
        observations, infos = self._observations(obs), self._infos(info)
        rewards = self._rewards(team)
        terms = dict.fromkeys(self.possible_agents, bool(terminated))
        truncs = dict.fromkeys(self.possible_agents, bool(truncated))
        if terminated or truncated:
            self.agents = []
        return observations, rewards, terms, truncs, infos

    def state(self) -> NDArray[np.float32]:
        """The global state: the single env's whole observation (every rod's row)."""
        return self.env.observation()

    def render(self) -> NDArray[np.uint8] | None:
        return self.env.render()

    def close(self) -> None:
        self.env.close()


def parallel_env(env_id: str = "sar_gym/FiveLink-v0", *, reward: str = "team",
                 **kwargs: Any) -> SARParallelEnv:
    """The per-rod PettingZoo env of a registered sar_gym id: ``kwargs`` are the id's env kwargs
    (conditions, ``action_mode``, ``render_mode``, ...), over the id's own defaults.

    Raises:
        ValueError: for an id that is not sar_gym's, or bad kwargs (as ``gym.make``).
    """
    try:
        spec = gym.spec(env_id)
    except gym.error.Error as e:
        raise ValueError(f"unknown env id {env_id!r}: {e}") from None
    if spec.entry_point != "sar_gym.envs.sar_env:SAREnv":
        raise ValueError(f"{env_id!r} is not a sar_gym env id")
    env = SAREnv(**{**spec.kwargs, **kwargs})
    return SARParallelEnv(env, reward=reward)
