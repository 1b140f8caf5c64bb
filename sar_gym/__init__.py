"""sar_gym: graph-based dynamics, decentralized control and RL environments for single articulated
robotic (SAR) systems, after Lane & Hyun, "Graph-Based Dynamics and Network Control of a Single
Articulated Robotic System".

The core is pure and array-in/array-out: :class:`Tree` (Section II) -> :class:`SARSystem`
(Theorem 1, Corollary 1) -> :mod:`sar_gym.control` (Section IV), all sharing one compiled kernel
(:mod:`sar_gym.kernel`). :func:`simulate` runs a :mod:`sar_gym.scenarios` task.
"""

from sar_gym import baselines, control, scenarios, trajectories
from sar_gym.dynamics import SARSystem
from sar_gym.envs import SAREnv, SARVectorEnv, register_envs
from sar_gym.graph import Tree
from sar_gym.scenarios import Scenario
from sar_gym.simulate import SimulationError, Trajectory, simulate

__version__ = "0.1.0"

register_envs()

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
    "scenarios",
    "simulate",
    "trajectories",
]
