"""PPO for sar_gym: rl-zoo3 hyperparameters, the vectorised training env and the model factory.

``hyperparams/ppo.yml`` is in rl-zoo3's format, so the same file drives ``train.py`` and
``python -m rl_zoo3.train --algo ppo --env sar_gym/TwoLink-v0 --gym-packages sar_gym -conf
hyperparams/ppo.yml``. Keys read here: ``n_envs``, ``n_timesteps``, ``policy``, ``normalize``,
``env_wrapper`` (the residual option, :class:`ResidualSettings`) and ``policy_kwargs`` (parsed,
never evaluated: :mod:`agents.training.kwargs_parser`); the rest go to PPO as they are.

On an env that checks collisions (issue 20: ``collisions`` not ``"off"``, so its ``info`` has
``cost``; the ``sar_gym/Safe*`` ids) the safe-RL settings of :class:`PPOConfig` apply (they are
not in the yml, which stays rl-zoo3's; ``train.py`` and :mod:`agents.training.variants` set them):

| setting | what |
|---|---|
| ``cost_penalty`` | w: PPO's reward is r − w c (:class:`CostPenaltyVecEnv`, c = ``info["cost"]``) |
| | for every variant but ``ppo_lagrangian``; 0 turns it off (:data:`DEFAULT_COST_PENALTY`) |
| ``lagrangian`` | ``ppo_lagrangian``: :class:`agents.training.lagrangian.PPOLagrangian`, these |
| | settings |
| ``shield`` | ``ppo_shielded``: every action through the CBF-QP filter |
| | (:class:`sar_gym.safety_filter.SafetyShield`, these kwargs) on each training env |

On a held upright (issue 22, SwingUp-v0) ``balance`` is ``ppo_balanced``'s: PPO acts through the
LQR's catch in evaluation, and with ``train`` in training too
(:class:`agents.training.balance.BalanceCatchVecEnv`, these kwargs).
"""

from __future__ import annotations

import ast
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import (
    DummyVecEnv,
    VecEnv,
    VecEnvWrapper,
    VecMonitor,
    VecNormalize,
)

import sar_gym  # noqa: F401  (registers the envs)
from agents.training.balance import BalanceCatchVecEnv, trains_through
from agents.training.kwargs_parser import parse_policy_kwargs
from agents.training.lagrangian import LagrangianSettings, PPOLagrangian, episode_costs
from agents.training.residual import ResidualSettings, ResidualVecEnv
from agents.training.resume import WRAPPER_STATE
from sar_gym.envs import SB3VecEnv

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "hyperparams" / "ppo.yml"
RESIDUAL_WRAPPER = "agents.training.residual.ResidualActionWrapper"
# train.py --policy: the config's own network (``mlp``) or the per-rod one
# (agents/training/rod_policy.py)
POLICIES = ("mlp", "rod")
ROD_POLICY_KWARGS = {"hidden": 64, "message_rounds": 2}  # + the config's log_std_init, ortho_init
# w of r - w c: one control period in contact weighs as much as a quarter of the worst tracking
# term (4, a rod pointing opposite to its target) and 10-1000x a tracking period's usual cost
DEFAULT_COST_PENALTY = 1.0


@dataclass(frozen=True)
class LinearSchedule:
    """rl-zoo3's ``lin_<value>`` (a learning rate or clip range in the yml): ``value`` times
    SB3's progress remaining, from ``value`` at the start of training to 0 at its end. A class,
    not a closure, so that configs compare equal and models pickle by value."""

    initial: float

    def __call__(self, progress_remaining: float) -> float:
        return progress_remaining * self.initial


SCHEDULED = ("learning_rate", "clip_range")  # the keys that may be lin_<value>, as in rl-zoo3


def _schedule(key: str, value: Any) -> Any:
    if not (isinstance(value, str) and value.startswith("lin_")):
        return value
    try:
        initial = float(value.removeprefix("lin_"))
    except ValueError:
        initial = float("nan")
    if not (np.isfinite(initial) and initial > 0):
        raise ValueError(f"{key}: a schedule is lin_<a number > 0> (rl-zoo3's), got {value!r}")
    return LinearSchedule(initial)


@dataclass(frozen=True)
class PPOConfig:
    """One env's entry of the hyperparameter file, split into what we build and what PPO takes."""

    env_id: str
    n_envs: int = 8
    n_timesteps: int = 100_000
    policy: Any = "MlpPolicy"  # an SB3 policy name or class
    normalize: dict[str, Any] | None = None  # VecNormalize's kwargs; None: no normalisation
    residual: ResidualSettings | None = None  # None: plain PPO
    ppo_kwargs: dict[str, Any] = field(default_factory=dict)
    raw: dict[str, Any] = field(default_factory=dict)
    # issue 20, where the env checks collisions (the module docstring)
    cost_penalty: float = DEFAULT_COST_PENALTY  # w of r - w c; not with ppo_lagrangian
    lagrangian: LagrangianSettings | None = None  # ppo_lagrangian: PPOLagrangian's settings
    shield: dict[str, Any] | None = None  # ppo_shielded: SafetyShield's kwargs
    balance: dict[str, Any] | None = None  # ppo_balanced: the LQR catch's kwargs (BalanceCatch)

    def __post_init__(self) -> None:
        w = self.cost_penalty
        if isinstance(w, bool) or not isinstance(w, int | float) or not np.isfinite(w) or w < 0:
            raise ValueError(f"cost_penalty must be a finite number >= 0, got {w!r}")
        if self.lagrangian is not None and self.shield is not None:
            raise ValueError("a config is ppo_lagrangian or ppo_shielded, not both")

    def penalty(self, venv: VecEnv) -> float | None:
        """The w of r − w c that trains on ``venv``: None where the env has no cost, for
        ``ppo_lagrangian`` (its multiplier weighs the cost) and for w = 0."""
        if self.lagrangian is not None or not self.cost_penalty or collisions_mode(venv) == "off":
            return None
        return float(self.cost_penalty)


def load_config(env_id: str, path: str | Path | None = None) -> PPOConfig:
    """Read ``env_id``'s entry from an rl-zoo3 hyperparameter file (``hyperparams/ppo.yml``)."""
    path = Path(path or DEFAULT_CONFIG)
    with open(path) as f:
        table = yaml.safe_load(f)
    if env_id not in table:
        raise ValueError(f"{path} has no entry for {env_id!r}; it has {sorted(table)}")
    raw = dict(table[env_id])
    hp = dict(raw)
    n_envs = int(hp.pop("n_envs", 8))
    n_timesteps = int(float(hp.pop("n_timesteps", 1e5)))
    policy = hp.pop("policy", "MlpPolicy")
    normalize = hp.pop("normalize", False)
    if isinstance(normalize, str):
        normalize = ast.literal_eval(normalize)  # literals only
    if normalize is True:  # rl-zoo3: VecNormalize with its defaults
        normalize = {}
    residual = _residual(hp.pop("env_wrapper", None))
    if isinstance(hp.get("policy_kwargs"), str):
        hp["policy_kwargs"] = parse_policy_kwargs(hp["policy_kwargs"])
    for key in SCHEDULED:
        if key in hp:
            hp[key] = _schedule(key, hp[key])
    return PPOConfig(env_id, n_envs, n_timesteps, policy,
                     None if normalize in (False, None) else dict(normalize), residual, hp, raw)


def with_policy(cfg: PPOConfig, policy: str, dim: int = 2) -> PPOConfig:
    """``cfg`` with the network ``policy`` names: ``"mlp"`` keeps the config's; ``"rod"`` puts
    :class:`~agents.training.rod_policy.RodPolicy` in its place (ROD_POLICY_KWARGS, the config's
    ``log_std_init`` and ``ortho_init``) and turns VecNormalize's observation statistics off,
    since they are per observation entry and so would tie the model to one tree size (its
    reward normalisation stays as configured). The env must observe its tree
    (``observe_tree=True``: train.py adds it)."""
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
    if policy == "mlp":
        return cfg
    from agents.training.rod_policy import RodPolicy

    own = cfg.ppo_kwargs.get("policy_kwargs") or {}
    kwargs = {**ROD_POLICY_KWARGS, "dim": dim,
              **{k: own[k] for k in ("log_std_init", "ortho_init") if k in own}}
    normalize = None if cfg.normalize is None else {**cfg.normalize, "norm_obs": False}
    if normalize is not None and not normalize.get("norm_reward", True):
        normalize = None  # nothing left to normalise
    return dataclasses.replace(cfg, policy=RodPolicy, normalize=normalize,
                               ppo_kwargs={**cfg.ppo_kwargs, "policy_kwargs": kwargs})


def _residual(wrapper: Any) -> ResidualSettings | None:
    """rl-zoo3's ``env_wrapper`` entry: only the residual wrapper, with or without kwargs."""
    if wrapper is None:
        return None
    settings = None
    for item in wrapper if isinstance(wrapper, list) else [wrapper]:
        name, kwargs = next(iter(item.items())) if isinstance(item, dict) else (item, {})
        if name != RESIDUAL_WRAPPER:
            raise ValueError(f"the only env_wrapper known is {RESIDUAL_WRAPPER}, got {name}")
        settings = ResidualSettings.from_kwargs(kwargs)
    return settings


def collisions_mode(venv: VecEnv) -> str:
    """The collisions mode of a training VecEnv of sar_gym envs (its first sub-env's config),
    ``"off"`` for one that has none."""
    try:
        config = venv.get_attr("config", [0])[0]
    except AttributeError:
        return "off"
    return str(getattr(config, "collisions", "off"))


class CostPenaltyVecEnv(VecEnvWrapper):
    """PPO's reward with the cost in it: r − w c per step, c = ``info["cost"]`` (Safety-Gym's
    penalty method; w = ``weight``). ``info`` is unchanged, so the cost is still there.

    Raises:
        ValueError: a step whose info has no cost (collisions off), or a weight < 0.
    """

    def __init__(self, venv: VecEnv, weight: float) -> None:
        if not (np.isfinite(weight) and weight >= 0):
            raise ValueError(f"the cost penalty weight must be finite and >= 0, got {weight!r}")
        super().__init__(venv)
        self.weight = float(weight)

    def reset(self) -> Any:
        return self.venv.reset()

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        costs = episode_costs(infos)
        return obs, (rewards - self.weight * costs).astype(rewards.dtype), dones, infos


# agents.training.resume checkpoints a training chain wrapper by wrapper: this one carries no state
WRAPPER_STATE.setdefault("CostPenaltyVecEnv", ())


def _shielded_env(env_id: str, env_kwargs: dict[str, Any], shield: dict[str, Any]) -> gym.Env:
    try:
        from sar_gym.safety_filter import SafetyShield
    except ImportError as e:  # the [safety] extra: qpsolvers
        raise ImportError(f"ppo_shielded trains through sar_gym.safety_filter.SafetyShield, "
                          f"which needs the [safety] extra (pip install -e '.[safety]'): {e}"
                          ) from e
    return SafetyShield(gym.make(env_id, **env_kwargs), **shield)


def make_vec_env(cfg: PPOConfig, n_envs: int, seed: int, env_kwargs: dict[str, Any] | None = None,
                 normalize: bool = True) -> VecEnv:
    """The training env: the native batch through its SB3 adapter (``ppo_shielded``: single
    envs, each behind its CBF-QP shield, in a DummyVecEnv, sub-env i seeded ``seed + i`` as the
    batch's), the LQR catch (``balance`` with ``train``) and the residual option if the config
    asks for them, episode statistics (VecMonitor),
    the cost penalty where the env has costs (:meth:`PPOConfig.penalty`; VecMonitor's returns
    stay the task's) and VecNormalize where configured."""
    kwargs = dict(env_kwargs or {})
    if cfg.shield is not None:
        shield = dict(cfg.shield)
        venv: VecEnv = DummyVecEnv([lambda: _shielded_env(cfg.env_id, kwargs, shield)
                                    for _ in range(n_envs)])
        venv.seed(seed)
    else:
        venv = SB3VecEnv(cfg.env_id, num_envs=n_envs, seed=seed, **kwargs)
    if trains_through(cfg.balance):  # under the residual: the catch sees the action sent
        venv = BalanceCatchVecEnv(venv, cfg.balance)
    if cfg.residual is not None:
        venv = ResidualVecEnv(venv, cfg.residual)
    venv = VecMonitor(venv)
    weight = cfg.penalty(venv)
    if weight is not None:
        venv = CostPenaltyVecEnv(venv, weight)
    if normalize and cfg.normalize is not None:
        kwargs = dict(cfg.normalize)
        kwargs.setdefault("gamma", cfg.ppo_kwargs.get("gamma", 0.99))
        venv = VecNormalize(venv, **kwargs)
    return venv


def make_model(cfg: PPOConfig, venv: VecEnv, seed: int, device: str = "auto",
               tensorboard_log: str | None = None, verbose: int = 0) -> PPO:
    """PPO with the configured hyperparameters (:class:`~agents.training.lagrangian.PPOLagrangian`
    for ``ppo_lagrangian``)."""
    algo, extra = PPO, {}
    if cfg.lagrangian is not None:
        algo, extra = PPOLagrangian, cfg.lagrangian.kwargs()
    model = algo(cfg.policy, venv, seed=seed, device=device, tensorboard_log=tensorboard_log,
                 verbose=verbose, **extra, **cfg.ppo_kwargs)
    frame = getattr(model.policy, "frame", None)  # RodPolicy: the layout it read, in the zip
    if frame is not None:
        model.policy_kwargs = {**model.policy_kwargs, "frame": frame}
    return model
