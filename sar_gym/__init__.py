"""sar_gym: graph-based dynamics, decentralized control and RL environments for single articulated
robotic (SAR) systems, after Lane & Hyun, "Graph-Based Dynamics and Network Control of a Single
Articulated Robotic System".

The core is pure and array-in/array-out: :class:`Tree` (Section II) -> :class:`SARSystem`
(Theorem 1, Corollary 1) -> :mod:`sar_gym.control` (Section IV), all sharing one compiled kernel
(:mod:`sar_gym.kernel`). :func:`simulate` runs a :mod:`sar_gym.scenarios` task.
"""

from typing import Any

# kernel raises an ImportError that says how to build sar_gym._core when it is missing
from sar_gym import baselines, control, kernel, scenarios, trajectories
from sar_gym.dynamics import SARSystem
from sar_gym.envs import SAREnv, SARVectorEnv, register_envs
from sar_gym.graph import Tree
from sar_gym.scenarios import Scenario
from sar_gym.simulate import SimulationError, Trajectory, simulate

__version__ = "0.1.0"

register_envs()


def parallel_env(env_id: str = "sar_gym/FiveLink-v0", **kwargs: Any) -> Any:
    """The per-rod PettingZoo ``ParallelEnv`` of ``env_id`` (agents ``rod_1`` … ``rod_{n-1}``);
    see :func:`sar_gym.envs.parallel.parallel_env`. Needs the ``multiagent`` extra."""
    from sar_gym.envs.parallel import parallel_env as make

    return make(env_id, **kwargs)


__all__ = [
    "SAREnv",
    "SARSystem",
    "SARVectorEnv",
    "Scenario",
    "SimulationError",
    "Trajectory",
    "Tree",
    "baselines",
    "control",
    "kernel",
    "parallel_env",
    "scenarios",
    "simulate",
    "trajectories",
]
