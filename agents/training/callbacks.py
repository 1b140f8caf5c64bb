"""Training-time evaluation: PPO's score beside the analytic controllers', on the same episodes."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize

from agents.evaluation.episodes import make_eval_env, run_episodes, score_metric
from agents.evaluation.policies import PPOPolicy
from agents.seeds import VALIDATION_SEED
from agents.training.balance import Catch
from agents.training.residual import Residual, ResidualSettings
from sar_gym.baselines import analytic_controller


class CompareCallback(BaseCallback):
    """Every ``eval_freq`` environment steps, evaluate the current PPO policy (deterministic) on
    ``episodes`` fixed validation episodes (seeded from VALIDATION_SEED) and log it next to the
    analytic controllers' scores on the very same episodes (``eval/<policy>_<metric>`` in
    TensorBoard: the return, the RMS edge error, the env's score where it is another, as the
    final edge error on the joint-torque ids (:func:`score_metric`), and the success); keeps
    the points for the learning-curve plot.

    Args:
        analytic: name -> gains (``{}`` for the paper's, ``{"kc": .., "kv": ..}`` otherwise).
        residual: the residual settings PPO trains with (None: plain PPO).
        shield: the CBF-QP filter's settings a ``ppo_shielded`` run trains behind (None:
            none): the policy is evaluated through the same filter, as it acts.
        env_kwargs: the task's kwargs (the nominal task: no conditions of a robust run).
        balance: the LQR catch's settings a ``ppo_balanced`` run acts through (None: none):
            the policy is evaluated through it, as it acts.

    Each point has ``timesteps``, ``wall_time_s`` (since training started) and the metrics.
    """

    def __init__(self, env_id: str, analytic: dict[str, dict[str, Any]], eval_freq: int,
                 episodes: int = 10, residual: ResidualSettings | None = None,
                 verbose: int = 0, env_kwargs: dict[str, Any] | None = None,
                 shield: dict[str, Any] | None = None,
                 balance: dict[str, Any] | None = None) -> None:
        super().__init__(verbose)
        self.env_id = env_id
        self.score = score_metric(env_id)
        self.eval_freq = int(eval_freq)
        self.env = make_eval_env(env_id, episodes, env_kwargs)
        self.residual = Residual(self.env, residual) if residual is not None else None
        self.shield = None if shield is None else dict(shield)
        self.balance = None if balance is None else Catch(self.env, balance)
        self.baselines: dict[str, dict[str, float]] = {}
        for name, gains in analytic.items():
            policy = analytic_controller(self.env, gains.get("kc"), gains.get("kv"))
            m = run_episodes(self.env, policy, VALIDATION_SEED).metrics
            self.baselines[name] = {k: float(np.mean(v)) for k, v in m.items()}
        self.points: list[dict[str, float]] = []
        self._last = 0
        self._t0 = time.perf_counter()
        self._resumed = False

    def _policy(self) -> PPOPolicy:
        venv = self.model.get_env()
        vn = venv if isinstance(venv, VecNormalize) else None
        return PPOPolicy(self.model, vn, self.residual, self.shield, self.balance)

    def evaluate_now(self) -> dict[str, float]:
        m = run_episodes(self.env, self._policy(), VALIDATION_SEED).metrics
        point = {"timesteps": float(self.num_timesteps),
                 "wall_time_s": round(time.perf_counter() - self._t0, 2),
                 **{k: float(np.mean(v)) for k, v in m.items()}}
        self.points.append(point)
        for key in dict.fromkeys(("return", "rms_edge_error", self.score, "success")):
            self.logger.record(f"eval/ppo_{key}", point[key])
            for name, scores in self.baselines.items():
                self.logger.record(f"eval/{name}_{key}", scores[key])
        if self.verbose:
            what = "rms" if self.score == "rms_edge_error" else self.score.replace("_", " ")
            print(f"[{self.num_timesteps:>8d} steps] PPO {what} {point[self.score]:.4f} m, "
                  + ", ".join(f"{n} {s[self.score]:.4f} m" for n, s in self.baselines.items()))
        return point

    def _on_training_start(self) -> None:
        if self._resumed:  # its evaluations so far came with the checkpoint
            return
        self._t0 = time.perf_counter()  # wall time since training started, evaluations included
        self.evaluate_now()

    def state(self) -> dict[str, Any]:
        """What a checkpoint keeps (agents/training/resume.py): the points and the wall time so
        far."""
        return {"points": self.points, "last": self._last,
                "wall_time_s": time.perf_counter() - self._t0}

    def restore(self, state: dict[str, Any]) -> None:
        """Go on from :meth:`state`: wall times count the run's time up to the checkpoint, then
        this process's (the time lost after the checkpoint is not counted)."""
        self.points = [dict(p) for p in state["points"]]
        self._last = int(state["last"])
        self._t0 = time.perf_counter() - float(state["wall_time_s"])
        self._resumed = True

    def _on_step(self) -> bool:
        if self.num_timesteps - self._last >= self.eval_freq:
            self._last = self.num_timesteps
            self.evaluate_now()
        return True

    def _on_training_end(self) -> None:
        if not self.points or self.points[-1]["timesteps"] != self.num_timesteps:
            self.evaluate_now()

    def to_dict(self) -> dict[str, Any]:
        return {"points": self.points, "baselines": self.baselines,
                "validation_seed": VALIDATION_SEED, "episodes": self.env.num_envs}
