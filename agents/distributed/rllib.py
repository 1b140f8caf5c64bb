"""RLlib PPO on a sar_gym env, single-agent or one shared policy per rod, compared with the
paper's analytic controller.

    python -m agents.rllib --env sar_gym/FiveLink-v0 --num-env-runners 1 --multi-agent --seed 0 \\
        --total-timesteps 2000000 --out runs/rllib-fivelink-rod
    python -m agents.rllib --env sar_gym/FiveLink-v0 --num-env-runners 2 --seed 0 \\
        --total-timesteps 500000 --out runs/rllib-fivelink
    python -m agents.rllib ... --address auto         # the cluster of `ray start --head`, same code
    python -m agents.evaluate --env sar_gym/FiveLink-v0 --model runs/rllib-fivelink-rod

Two modes, both RLlib's new API stack (torch, ``DefaultPPOTorchRLModule``):

- **single-agent** (default): PPO on the env through sar_gym's *native* vector env.
  ``config.environment("sar_gym:<id>")`` with ``gym_env_vectorize_mode=VECTOR_ENTRY_POINT``
  makes each env runner's ``gym.make_vec`` call sar_gym's ``vector_entry_point``, so it holds
  one :class:`~sar_gym.envs.SARVectorEnv` of ``--num-envs-per-env-runner`` sub-envs (NEXT_STEP
  autoreset, which RLlib's env runner handles) stepped in one compiled call.
- **multi-agent** (``--multi-agent``): PPO with ONE policy (module id :data:`MODULE_ID`) shared
  by every rod, over ``sar_gym.parallel_env(id, reward=--reward)`` wrapped in RLlib's
  ``ParallelPettingZooEnv`` and registered with ``ray.tune.register_env``. Each rod sees its own
  row of the observation and its upstream rod's (zeros at the leader) and chooses its own u_j:
  the paper's decentralized information pattern.

``--total-timesteps`` counts **env steps** in both modes (one env step is one step of every rod:
5 agent steps on FiveLink), and so do ``train_batch_size`` and the learning curve's x axis.

**Observations** are fed raw: every entry of a rod's row is in units of its length and O(1)
(directions ±1; rates, desired rates and accelerations a few rad/s(²) on the fixed tasks), so
there is no normalisation state for the policy adapter to reproduce.

**Hyperparameters** (:data:`HYPERPARAMS`, overridable with ``--hparams '{"lr": 1e-4}'``):

| | single-agent | multi-agent (per rod) |
|---|---|---|
| train batch (env steps); envs per env runner | 2048; 8 | 2000; 16 |
| minibatch (agent steps), epochs | 256, 10 | 500, 10 (200 updates per batch) |
| learning rate | 3e-4 | 1e-3, linearly down to 1e-4 over the run |
| gamma, lambda, clip, entropy | 0.99, 0.95, 0.2, 0 | 0.99, 0.95, 0.2, 0 |
| gradient clip 0.5 on | the global norm | each tensor's norm (``grad_clip_by="norm"``) |
| network (tanh MLP, separate critic) | 64 × 64 | 64 × 64 |
| log std | free, starts at -1.5 | free, starts at -1.5 |
| reward | the env's | ``local`` (each rod's own terms) × 0.1 |

The single-agent column is ``hyperparams/ppo.yml``'s plain PPO (SB3's) in RLlib's names. The
multi-agent column comes from 300k-step runs on FiveLink (1 env runner, seed 0; validation RMS
edge error at 300k, paper gains 0.077 m): the ppo.yml-like settings (batch 4000, minibatch 2000,
lr 3e-4, global-norm clip, raw local rewards) reached only 0.36 m at 200k; the critic could not
follow returns of O(100) while a global-norm clip of 0.5 shrank every step, policy included.
Rewards × 0.1 and a clip per tensor (with 10× the updates per sample): 0.065 m; lr 1e-3: 0.057
m, but unsteady; lr annealed from 1e-3 to 1e-4: 0.045 m (0.042 m on 20 held-out episodes, the
paper gains 0.073 m), first below the paper gains at 100k env steps.

**After training** the learner's RLModule goes to ``DIR/checkpoint/``: its weights
(``module.pt``, a torch ``state_dict``, read back with ``weights_only=True``) and what builds it
(``module.json``: the module class, its spaces and ``model_config``), not RLlib's Algorithm
checkpoint, whose pickles hold code and this machine's paths (:func:`save_module`,
:func:`load_module`, which still reads such a checkpoint of an older run). :class:`RLlibPolicy`
(the repo's ``predict(raw_obs) -> (actions, None)`` interface) loads the module from it, without
an Algorithm. Its deterministic action is the Gaussian's mean, clipped to [-1, 1];
for the per-rod policy it splits each env observation into per-rod rows with
``SARParallelEnv._observations`` itself (the code the training env ran). It is then compared
with ``baseline`` (paper gains) and ``baseline_tuned`` (:mod:`agents.evaluation.tuning`) on
``--episodes`` held-out episodes of the raw env by
:func:`agents.evaluation.comparison.run_comparison`, as ``train.py`` does, and
``python -m agents.evaluate --model DIR`` accepts the folder.

Outputs in ``DIR``: ``checkpoint/`` (``module.pt`` and ``module.json``), ``rllib.json`` (the
command, settings, env steps, wall time, machine, the learning curve on validation episodes),
``report.json`` / ``report.md`` (key ``ppo``: the RLlib policy), ``learning_curve.png``,
``tracking.png`` and the GIFs. No absolute path of this machine is written.

Ray: without ``--address`` a local Ray starts in this process (``address="local"``, no
dashboard, a logical CPU per env runner and one for the learner, which runs here); with it,
``ray.init(address=...)`` joins a running cluster and the code is the same. Its workers import
``agents.rllib`` (the env creator, the module class) and ``sar_gym``: on other machines, install
this repository there too (``pip install -e .``).

Seeds: ``--seed`` seeds RLlib (``config.debugging(seed=...)``); env runner w's sub-env i starts
from seed + w + i (RLlib's scheme, so neighbouring runners share all but one start seed; their
policies' samples differ), all below the held-out ranges of :mod:`agents.seeds`. The learning
curve's validation episodes are seeded from ``VALIDATION_SEED``, the final comparison's from
``EVAL_SEED``.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from numpy.typing import NDArray
from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

import sar_gym
from agents import progress as pg
from agents.cli import ENV_ERRORS, user_errors
from agents.evaluation.comparison import parse_json_object
from agents.evaluation.report import machine as report_machine
from agents.seeds import EVAL_SEED, TRAINING_SEED, VALIDATION_SEED, check_training_seed
from agents.training.artifacts import (
    REPO,
    RLLIB_CHECKPOINT,
    RLLIB_META_FILE,
    ModelEnvMismatch,
    is_rllib_run,
    portable_path,
)

MODULE_ID = "rod"  # the one policy every rod shares (multi-agent)
SINGLE_MODULE_ID = "default_policy"  # RLlib's DEFAULT_MODULE_ID (single-agent)
ROD_ENV = "sar_gym_rods"  # the ray.tune.register_env name of the per-rod env
CHECKPOINT_DIR = RLLIB_CHECKPOINT
META_FILE = RLLIB_META_FILE
MODULE_STATE = "module.pt"  # in CHECKPOINT_DIR: the module's torch state_dict, tensors only
MODULE_SPEC = "module.json"  # in CHECKPOINT_DIR: what builds the module before loading its state
MODULE_FORMAT = "sar_gym.rllib.module/1"
REWARDS = ("team", "local")

# PPO settings per mode (keys: PPOConfig.training's, plus the network's and the env runners').
_COMMON = {"lr": 3e-4, "lr_end": None, "gamma": 0.99, "lambda_": 0.95, "clip_param": 0.2,
           "num_epochs": 10, "grad_clip": 0.5, "grad_clip_by": "global_norm",
           "entropy_coeff": 0.0, "vf_loss_coeff": 0.5, "use_kl_loss": False,
           "vf_clip_param": 1e6,  # RLlib clamps the value loss itself: no clipping, as SB3
           "hiddens": [64, 64], "activation": "tanh", "log_std_init": -1.5,
           "num_envs_per_env_runner": 8}
HYPERPARAMS: dict[str, dict[str, Any]] = {
    # hyperparams/ppo.yml's plain PPO (SB3's) in RLlib's names
    "single": {**_COMMON, "train_batch_size": 2048, "minibatch_size": 256,
               "total_timesteps": 500_000},
    # chosen by short runs on FiveLink (module docstring)
    "multi": {**_COMMON, "lr": 1e-3, "lr_end": 1e-4, "grad_clip_by": "norm",
              "train_batch_size": 2000, "minibatch_size": 500, "num_envs_per_env_runner": 16,
              "reward": "local", "reward_scale": 0.1, "total_timesteps": 2_000_000},
}
_TRAINING_KEYS = ("gamma", "lambda_", "clip_param", "num_epochs", "grad_clip",
                  "grad_clip_by", "entropy_coeff", "vf_loss_coeff", "use_kl_loss", "vf_clip_param",
                  "minibatch_size")


# -- the environments ------------------------------------------------------------------------------


class ScaledRewardEnv(ParallelPettingZooEnv):
    """RLlib's ``ParallelPettingZooEnv`` with every reward multiplied by ``scale`` (a constant:
    the same optimal policy, a critic whose targets are O(1))."""

    def __init__(self, env: Any, scale: float = 1.0) -> None:
        super().__init__(env)
        self.scale = float(scale)

    def step(self, action_dict: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        obs, rewards, terminated, truncated, infos = super().step(action_dict)
        if self.scale != 1.0:
            rewards = {a: r * self.scale for a, r in rewards.items()}
        return obs, rewards, terminated, truncated, infos


def rod_env(config: dict[str, Any]) -> ScaledRewardEnv:
    """The per-rod env for RLlib (the ``register_env`` creator): ``sar_gym.parallel_env`` of
    ``config["env_id"]`` with ``config["reward"]`` and ``config["env_kwargs"]``, wrapped in
    ``ParallelPettingZooEnv`` (rewards times ``config["reward_scale"]``)."""
    par = sar_gym.parallel_env(config["env_id"], reward=config.get("reward", "team"),
                               **dict(config.get("env_kwargs") or {}))
    return ScaledRewardEnv(par, config.get("reward_scale", 1.0))


def to_rod(agent_id: Any, episode: Any = None, **kwargs: Any) -> str:
    """RLlib's policy_mapping_fn: every rod acts with the one shared module."""
    return MODULE_ID


class SARPPOTorchRLModule(DefaultPPOTorchRLModule):
    """RLlib's PPO module whose free log-std starts at ``model_config["log_std_init"]``: RLlib
    starts it at 0 (σ = 1 on a [-1, 1] action), SB3's config for these envs at -1.5."""

    def setup(self) -> None:
        super().setup()
        init = (self.model_config or {}).get("log_std_init")
        log_std = getattr(self.pi, "log_std", None)
        if init is not None and isinstance(log_std, torch.nn.Parameter):
            with torch.no_grad():
                log_std.fill_(float(init))


# -- the RLlib config ------------------------------------------------------------------------------


def hyperparams(multi_agent: bool, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The mode's :data:`HYPERPARAMS` updated by ``overrides``; ValueError for an unknown key."""
    base = dict(HYPERPARAMS["multi" if multi_agent else "single"])
    unknown = sorted(set(overrides or {}) - set(base))
    if unknown:
        raise ValueError(f"unknown hyperparameter(s) {unknown}; known: {sorted(base)}")
    return {**base, **(overrides or {})}


def build_config(env_id: str, *, multi_agent: bool = False, num_env_runners: int = 1,
                 seed: int = TRAINING_SEED, hp: dict[str, Any] | None = None,
                 env_kwargs: dict[str, Any] | None = None) -> Any:
    """The ``PPOConfig`` of one run (``hp``: :func:`hyperparams`' dict; its reward, for the
    per-rod env). The per-rod env must be registered first (:func:`register_rod_env`)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    hp = hp or hyperparams(multi_agent)
    model_config = {"fcnet_hiddens": list(hp["hiddens"]), "fcnet_activation": hp["activation"],
                    "free_log_std": True, "vf_share_layers": False,
                    "log_std_init": hp["log_std_init"]}
    module = RLModuleSpec(module_class=SARPPOTorchRLModule, model_config=model_config)
    lr = hp["lr"]
    if hp.get("lr_end") is not None:  # linear from lr to lr_end over the run's env steps
        lr = [[0, float(hp["lr"])], [int(hp["total_timesteps"]), float(hp["lr_end"])]]
    config = (PPOConfig()
              .framework("torch")
              .env_runners(num_env_runners=num_env_runners,
                           num_envs_per_env_runner=int(hp["num_envs_per_env_runner"]),
                           num_cpus_per_env_runner=1)
              .learners(num_learners=0)  # the learner runs in this process
              .training(train_batch_size_per_learner=int(hp["train_batch_size"]), lr=lr,
                        **{k: hp[k] for k in _TRAINING_KEYS})
              .debugging(seed=seed))
    if multi_agent:
        config = (config
                  .environment(ROD_ENV, env_config={"env_id": env_id, "reward": hp["reward"],
                                                    "reward_scale": hp["reward_scale"],
                                                    "env_kwargs": dict(env_kwargs or {})})
                  .multi_agent(policies={MODULE_ID}, policy_mapping_fn=to_rod,
                               count_steps_by="env_steps")
                  .rl_module(rl_module_spec=MultiRLModuleSpec(
                      rl_module_specs={MODULE_ID: module})))
    else:
        config = (config
                  .environment(f"sar_gym:{env_id}", env_config=dict(env_kwargs or {}))
                  .env_runners(gym_env_vectorize_mode=gym.VectorizeMode.VECTOR_ENTRY_POINT)
                  .rl_module(rl_module_spec=module))
    return config


def register_rod_env() -> None:
    """Register :func:`rod_env` with Tune's registry under :data:`ROD_ENV`."""
    from ray.tune.registry import register_env

    register_env(ROD_ENV, rod_env)


def start_ray(address: str | None, num_env_runners: int) -> bool:
    """Connect to ``address``, or start a local Ray in-process (no dashboard) with a logical CPU
    for each env runner and the learner. Returns whether this call started it (an initialised
    Ray, e.g. a test's, is used as it is)."""
    import ray

    if ray.is_initialized():
        return False
    if address:
        ray.init(address=address, include_dashboard=False, logging_level="WARNING")
    else:
        # address="local": a new instance even where another Ray runs on this machine
        ray.init(address="local", num_cpus=max(os.cpu_count() or 1, num_env_runners + 1),
                 include_dashboard=False, logging_level="WARNING")
    return True


def env_steps(result: dict[str, Any]) -> int:
    """Env steps sampled so far, from an ``Algorithm.train()`` result."""
    from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME

    return int(result.get(ENV_RUNNER_RESULTS, {}).get(NUM_ENV_STEPS_SAMPLED_LIFETIME, 0))


def diagnostics(result: dict[str, Any], module_id: str) -> dict[str, float]:
    """A few numbers of an ``Algorithm.train()`` result worth logging: the training episodes'
    mean return (summed over agents) and length, and the learner's entropy, KL and value-function
    explained variance for ``module_id``."""
    from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, LEARNER_RESULTS

    runners = result.get(ENV_RUNNER_RESULTS, {})
    learner = result.get(LEARNER_RESULTS, {}).get(module_id, {})
    values = {"episode_return_mean": runners.get("episode_return_mean"),
              "episode_len_mean": runners.get("episode_len_mean"),
              "entropy": learner.get("entropy"), "mean_kl": learner.get("mean_kl_loss"),
              "vf_explained_var": learner.get("vf_explained_var")}
    return {k: round(float(v), 4) for k, v in values.items()
            if v is not None and np.isfinite(float(v))}


# -- the policy adapter ----------------------------------------------------------------------------


def module_path(checkpoint: str | Path, module_id: str) -> Path:
    """Where an RLlib Algorithm checkpoint (an older run's) keeps the learner's RLModule
    ``module_id``."""
    from ray.rllib.core import (
        COMPONENT_LEARNER,
        COMPONENT_LEARNER_GROUP,
        COMPONENT_RL_MODULE,
    )

    return (Path(checkpoint).resolve() / COMPONENT_LEARNER_GROUP / COMPONENT_LEARNER
            / COMPONENT_RL_MODULE / module_id)


def _box_to_json(space: gym.spaces.Box) -> dict[str, Any]:
    """A Box as JSON: bounds as one number when uniform, non-finite ones as "inf"/"-inf"."""
    if not isinstance(space, gym.spaces.Box):
        raise ValueError(f"only Box spaces can be saved with the module, got {space!r}")

    def bound(a: NDArray) -> Any:
        values = [v if np.isfinite(v) else str(v) for v in np.asarray(a, np.float64).ravel()
                  .tolist()]
        return values[0] if len(set(values)) == 1 else values

    return {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype),
            "low": bound(space.low), "high": bound(space.high)}


def _box_from_json(d: dict[str, Any]) -> gym.spaces.Box:
    """The inverse of :func:`_box_to_json` (ValueError naming what is malformed)."""
    if not isinstance(d, dict) or d.get("type") != "Box":
        raise ValueError(f"{MODULE_SPEC}: expected a space {{'type': 'Box', ...}}, got {d!r}")
    shape, dtype = tuple(int(n) for n in d["shape"]), np.dtype(d["dtype"])

    def bound(v: Any) -> NDArray:
        return np.broadcast_to(np.asarray(v, np.float64), shape).astype(dtype)

    return gym.spaces.Box(bound(d["low"]), bound(d["high"]), shape, dtype)


def write_module(folder: str | Path, module_id: str, state: dict[str, Any],
                 observation_space: gym.spaces.Box, action_space: gym.spaces.Box,
                 model_config: dict[str, Any]) -> Path:
    """Write an RLModule of class :class:`SARPPOTorchRLModule` to ``folder``: ``module.pt`` (its
    ``state``, a name -> array mapping, as torch tensors) and ``module.json`` (its id, class,
    spaces and ``model_config``). Plain data only: no pickled code, no path. Returns ``folder``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tensors = {k: torch.as_tensor(np.asarray(v)).clone() for k, v in state.items()}
    torch.save(tensors, folder / MODULE_STATE)
    spec = {"format": MODULE_FORMAT, "module_id": module_id,
            "module_class": f"{__name__}.{SARPPOTorchRLModule.__name__}",
            "inference_only": False, "model_config": dict(model_config),
            "observation_space": _box_to_json(observation_space),
            "action_space": _box_to_json(action_space),
            "versions": {"ray": _ray_version(), "torch": torch.__version__}}
    (folder / MODULE_SPEC).write_text(json.dumps(spec, indent=2) + "\n")
    return folder


def _ray_version() -> str:
    import ray

    return ray.__version__


def save_module(algo: Any, module_id: str, folder: str | Path) -> Path:
    """Write ``algo``'s learner RLModule ``module_id`` (the whole module, critic included, as
    it trains) to ``folder`` with :func:`write_module`; the env runners' copy of the module
    gives the spaces and settings. Returns ``folder``."""
    from ray.rllib.core import COMPONENT_LEARNER, COMPONENT_RL_MODULE

    state = algo.learner_group.get_state(
        components=f"{COMPONENT_LEARNER}/{COMPONENT_RL_MODULE}/{module_id}")
    state = state[COMPONENT_LEARNER][COMPONENT_RL_MODULE][module_id]
    module = algo.get_module(module_id)
    return write_module(folder, module_id, state, module.observation_space,
                        module.action_space, module.model_config)


LEGACY_MODULE_CLASS = "agents.rllib.SARPPOTorchRLModule"


def load_module(folder: str | Path, module_id: str | None = None) -> Any:
    """The RLModule saved in ``folder`` by :func:`save_module`, built from ``module.json`` and
    its weights loaded from ``module.pt`` (tensors only: ``torch.load(weights_only=True)``), in
    eval mode. A folder without ``module.json`` is read as an older run's RLlib Algorithm
    checkpoint (``RLModule.from_checkpoint``: pickles, trusted files only).

    Raises:
        FileNotFoundError: if ``folder`` holds neither.
        ValueError: on a ``module.json`` of another format, class or module id than expected.
    """
    from ray.rllib.core.rl_module.rl_module import RLModule, RLModuleSpec

    folder = Path(folder)
    if not (folder / MODULE_SPEC).is_file():
        legacy = module_path(folder, module_id) if module_id else None
        if legacy is None or not legacy.is_dir():
            raise FileNotFoundError(f"{folder} holds no {MODULE_SPEC} and {MODULE_STATE} "
                                    "(agents.rllib's saved module) nor an RLlib checkpoint")
        module = RLModule.from_checkpoint(legacy)
        module.eval()
        return module
    spec = json.loads((folder / MODULE_SPEC).read_text())
    expected = {"format": MODULE_FORMAT,
                "module_class": f"{__name__}.{SARPPOTorchRLModule.__name__}"}
    if module_id is not None:
        expected["module_id"] = module_id
    # the class's name before agents/ was grouped by role (issue 21): committed runs say it
    spec = {**spec, "module_class": {LEGACY_MODULE_CLASS: expected["module_class"]}.get(
        spec.get("module_class"), spec.get("module_class"))}
    for key, want in expected.items():
        if spec.get(key) != want:
            raise ValueError(f"{folder / MODULE_SPEC}: {key} must be {want!r}, got "
                             f"{spec.get(key)!r}")
    module = RLModuleSpec(module_class=SARPPOTorchRLModule,
                          observation_space=_box_from_json(spec["observation_space"]),
                          action_space=_box_from_json(spec["action_space"]),
                          inference_only=bool(spec.get("inference_only", False)),
                          model_config=dict(spec["model_config"])).build()
    state = torch.load(folder / MODULE_STATE, map_location="cpu", weights_only=True)
    module.load_state_dict(state, strict=True)
    module.eval()
    return module


class RLlibPolicy:
    """An RLlib RLModule acting on raw (batched) observations of a sar_gym env.

    Args:
        module: the trained RLModule (single-agent: the env's whole observation; per-rod: one
            rod's row and its upstream rod's).
        rods: for the per-rod module, the ``SARParallelEnv`` of the task, whose
            ``_observations`` splits each env observation as the training env did; None for the
            single-agent module.
    """

    def __init__(self, module: Any, rods: Any = None) -> None:
        self.module = module
        self.rods = rods
        self._dist = module.get_inference_action_dist_cls()
        space = module.action_space
        self._low, self._high = space.low, space.high
        if rods is not None:
            spec = rods.sar_spec
            self._tree_varies = spec.tree_varies
            self._upstream = spec.obs.slice("upstream").start if spec.obs.tree else None

    @property
    def multi_agent(self) -> bool:
        return self.rods is not None

    def rod_observations(self, obs: NDArray) -> NDArray[np.float32]:
        """(B, size) env observations -> (B, rods, 2 × per_rod), row j what agent ``rod_{j+1}``
        of ``sar_gym.parallel_env`` sees (its ``_observations``, applied to each row)."""
        obs = np.asarray(obs, dtype=np.float32)
        par, out = self.rods, []
        for row in obs:
            if self._tree_varies:  # this episode's tree: its upstream rods, from the row
                par._upstream = par.sar_spec.obs.rods(row)[:, self._upstream].astype(np.intp)
            out.append(np.stack(list(par._observations(row).values())))
        return np.stack(out)

    def module_actions(self, x: NDArray, deterministic: bool = True) -> NDArray[np.float32]:
        """The module's actions for a batch of its own inputs ``x`` (N, obs): the Gaussian's
        mean (or a sample), clipped to the action space."""
        from ray.rllib.core.columns import Columns

        with torch.no_grad():
            out = self.module.forward_inference({Columns.OBS: torch.as_tensor(x)})
            dist = self._dist.from_logits(out[Columns.ACTION_DIST_INPUTS])
            a = (dist.to_deterministic() if deterministic else dist).sample().numpy()
        return np.clip(a, self._low, self._high).astype(np.float32)

    def predict(self, observation: NDArray, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[NDArray[np.float32], None]:
        """Actions (B, act_dim) for observations (B, obs_dim); one observation (obs_dim,), as
        a single env gives it (the GIFs), gets one action (act_dim,)."""
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        obs = obs[None] if single else obs
        if not self.multi_agent:
            a = self.module_actions(obs, deterministic)
        else:
            x = self.rod_observations(obs)
            B, n, width = x.shape
            a = self.module_actions(x.reshape(B * n, width), deterministic).reshape(B, -1)
        return (a[0] if single else a), None  # rod-major, as SARParallelEnv.step assembles it

    @classmethod
    def from_module(cls, module: Any, env_id: str, multi_agent: bool,
                    env_kwargs: dict[str, Any] | None = None) -> RLlibPolicy:
        """The adapter of ``module`` on ``env_id`` (``env_kwargs``: the task's)."""
        rods = None
        if multi_agent:
            rods = sar_gym.parallel_env(env_id, **dict(env_kwargs or {}))
            rods.reset(seed=0)  # the tree's upstream rods (fixed unless the tree varies)
            obs, act = rods.observation_space(MODULE_ID), rods.action_space(MODULE_ID)
        else:
            probe = gym.make(env_id, **dict(env_kwargs or {}))
            obs, act = probe.observation_space, probe.action_space
            probe.close()
        for what, mine, theirs in (("observations", module.observation_space, obs),
                                   ("actions", module.action_space, act)):
            if mine.shape != theirs.shape:
                per = "per rod " if multi_agent else ""
                raise ModelEnvMismatch(f"the RLlib module acts on {what} {per}of shape "
                                       f"{mine.shape}; {env_id} has {what} {per}of shape "
                                       f"{theirs.shape}")
        return cls(module, rods)

    @classmethod
    def load(cls, path: str | Path, env_id: str | None = None,
             env_kwargs: dict[str, Any] | None = None) -> RLlibPolicy:
        """The policy of the run folder ``path`` (``rllib.json`` and ``checkpoint/``) on
        ``env_id`` (default: the run's env), from the learner's RLModule alone
        (:func:`load_module`).

        Raises FileNotFoundError for a folder that is not a run's, and ModelEnvMismatch for an
        env the module does not fit: a single-agent module fits its own env only, the per-rod
        one any env whose rods have rows of its width (it acts on trees of other sizes)."""
        meta = read_meta(path)
        multi = bool(meta["multi_agent"])
        if env_id is not None and env_id != meta["env_id"] and not multi:
            raise ModelEnvMismatch(f"{path} was trained on {meta['env_id']} (its {META_FILE}),"
                                   f" not on {env_id}: evaluate it with --env {meta['env_id']}")
        module = load_module(Path(path) / CHECKPOINT_DIR, meta["module_id"])
        kwargs = (meta.get("env_kwargs") or {}) if env_kwargs is None else env_kwargs
        return cls.from_module(module, env_id or meta["env_id"], multi, kwargs)


def read_meta(path: str | Path) -> dict[str, Any]:
    """``rllib.json`` of a run folder (FileNotFoundError naming what is expected)."""
    if not is_rllib_run(path):
        raise FileNotFoundError(f"{path} is not an agents.rllib run folder (expected "
                                f"{META_FILE} and {CHECKPOINT_DIR}/ in it)")
    return json.loads((Path(path) / META_FILE).read_text())


# -- training --------------------------------------------------------------------------------------


@dataclass
class Args:
    env: str = "sar_gym/FiveLink-v0"
    num_env_runners: int = 1
    multi_agent: bool = False
    seed: int = TRAINING_SEED
    total_timesteps: int | None = None  # default: the mode's HYPERPARAMS
    out: Path | None = None  # default: runs/rllib-<env>-<mode>-s<seed>
    num_envs_per_env_runner: int | None = None  # default: the mode's HYPERPARAMS
    episodes: int = 50
    address: str | None = None
    reward: str | None = None  # multi-agent; default: the mode's HYPERPARAMS
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    tuned_gains: dict[str, Any] | None = None
    hparams: dict[str, Any] = field(default_factory=dict)
    eval_every: int | None = None  # default: 10 evaluations per run
    val_episodes: int = 16
    gifs: bool = True
    quiet: bool = False  # no progress on stderr (agents/progress.py); stdout is the same


def parse_args(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(prog="python -m agents.rllib",
                                description=__doc__.splitlines()[0])
    p.add_argument("--env", default=Args.env, help="registered sar_gym id")
    p.add_argument("--num-env-runners", type=int, default=Args.num_env_runners,
                   help="RLlib env runners (Ray actors, one CPU each); 0: sample in this process")
    p.add_argument("--multi-agent", action="store_true",
                   help="one shared policy per rod over sar_gym.parallel_env")
    p.add_argument("--seed", type=int, default=Args.seed, help="training seed")
    p.add_argument("--total-timesteps", type=int, default=None,
                   help="env steps to train (not agent steps); default: 2M multi-agent, 500k "
                        "single-agent")
    p.add_argument("--out", type=Path, default=None, help="output folder")
    p.add_argument("--num-envs-per-env-runner", type=int, default=None,
                   help="sub-envs per env runner (default 8)")
    p.add_argument("--episodes", type=int, default=Args.episodes,
                   help="held-out episodes per policy in the final comparison")
    p.add_argument("--address", default=None,
                   help="an existing Ray cluster (ray.init(address=...)); default: a local Ray "
                        "started in this process")
    p.add_argument("--reward", choices=REWARDS, default=None,
                   help="multi-agent: 'local' (each rod's own terms, default) or 'team' (the "
                        "env's reward for every rod)")
    p.add_argument("--env-kwargs", default=None,
                   help='env kwargs as JSON, e.g. \'{"obs_noise": 0.05}\' (training and '
                        'comparison)')
    p.add_argument("--tuned-gains", default=None,
                   help="baseline_tuned's gains as JSON, e.g. '{\"kc\": 80, \"kv\": 20}'; "
                        "default: searched afresh (agents/evaluation/tuning.py)")
    p.add_argument("--hparams", default=None,
                   help="PPO overrides as JSON, e.g. '{\"lr\": 1e-4, \"train_batch_size\": "
                        "8000}' (keys of agents.distributed.rllib.HYPERPARAMS)")
    p.add_argument("--eval-every", type=int, default=None,
                   help="env steps between evaluations on validation episodes (default: 10 "
                        "per run)")
    p.add_argument("--val-episodes", type=int, default=Args.val_episodes,
                   help="validation episodes per evaluation during training")
    p.add_argument("--gifs", action=argparse.BooleanOptionalAction, default=True,
                   help="render a GIF of each policy")
    pg.add_quiet_flag(p)
    a = p.parse_args(argv)
    for flag, value, least in (("--num-env-runners", a.num_env_runners, 0),
                               ("--total-timesteps", a.total_timesteps, 1),
                               ("--num-envs-per-env-runner", a.num_envs_per_env_runner, 1),
                               ("--episodes", a.episodes, 1),
                               ("--eval-every", a.eval_every, 1),
                               ("--val-episodes", a.val_episodes, 1)):
        if value is not None and value < least:
            p.error(f"{flag} must be an integer >= {least}, got {value}")
    if a.reward == "local" and not a.multi_agent:
        p.error("--reward local needs --multi-agent (the single-agent env has one reward)")
    with user_errors(p):
        env_kwargs = parse_json_object(a.env_kwargs, "--env-kwargs")
        tuned = parse_json_object(a.tuned_gains, "--tuned-gains") if a.tuned_gains else None
        overrides = parse_json_object(a.hparams, "--hparams")
        hyperparams(a.multi_agent, overrides)
    if tuned is not None:
        for key in ("kc", "kv"):
            value = tuned.get(key)
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                p.error(f"--tuned-gains needs positive numbers kc and kv, got {a.tuned_gains!r}")
    # a sar_gym id (gymnasium's NameNotFound, or ValueError) whose env takes these kwargs
    with user_errors(p, f"--env {a.env} with --env-kwargs {json.dumps(env_kwargs)}: ",
                     ENV_ERRORS):
        sar_gym.parallel_env(a.env, **env_kwargs).close()
    with user_errors(p, "--seed: "):
        envs = a.num_envs_per_env_runner or hyperparams(a.multi_agent)["num_envs_per_env_runner"]
        check_training_seed(a.seed, a.num_env_runners + envs)
    return Args(a.env, a.num_env_runners, a.multi_agent, a.seed, a.total_timesteps, a.out,
                a.num_envs_per_env_runner, a.episodes, a.address, a.reward, env_kwargs, tuned,
                overrides, a.eval_every, a.val_episodes, a.gifs, a.quiet)


class Validation:
    """RMS edge error of the policy under training on fixed validation episodes (seeded
    ``VALIDATION_SEED + i``), beside the analytic controllers' on the same episodes."""

    def __init__(self, env_id: str, episodes: int, tuned: dict[str, Any] | None,
                 env_kwargs: dict[str, Any] | None, multi_agent: bool) -> None:
        from agents.evaluation.episodes import make_eval_env, run_episodes
        from agents.evaluation.policies import analytic_policies

        self.env_id, self.multi_agent, self.env_kwargs = env_id, multi_agent, env_kwargs
        self.env = make_eval_env(env_id, episodes, env_kwargs)
        self._run = run_episodes
        self.baselines = {name: float(run_episodes(self.env, pol, VALIDATION_SEED)
                                      .metrics["rms_edge_error"].mean())
                          for name, pol in analytic_policies(self.env, tuned).items()}
        self.points: list[dict[str, float]] = []

    def __call__(self, module: Any, timesteps: int, wall_s: float) -> dict[str, float]:
        policy = RLlibPolicy.from_module(module, self.env_id, self.multi_agent, self.env_kwargs)
        rms = float(self._run(self.env, policy, VALIDATION_SEED).metrics["rms_edge_error"]
                    .mean())
        point = {"timesteps": int(timesteps), "wall_time_s": round(wall_s, 1),
                 "rms_edge_error": rms}
        self.points.append(point)
        return point


def portable_command(argv: list[str], out: Path) -> str:
    """The command line of this run, its ``--out`` relative to the repository (``DIR`` when the
    folder lies outside it), so that no absolute path of this machine is recorded."""
    where = Path(out).resolve()
    shown = where.relative_to(REPO).as_posix() if where.is_relative_to(REPO) else "DIR"
    words, skip = [], False
    for word in argv:
        if skip:
            words.append(shown)
            skip = False
        elif word == "--out":
            words.append(word)
            skip = True
        elif word.startswith("--out="):
            words.append(f"--out={shown}")
        else:
            words.append(word)
    return "python -m agents.rllib " + shlex.join(words)


def machine() -> dict[str, Any]:
    import ray

    return {**report_machine(), "ray": ray.__version__}


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = parse_args(argv)
    with pg.unless_quiet(args):
        return _main(args, argv)


def _main(args: Args, argv: list[str] | None) -> dict[str, Any]:
    import ray

    torch.set_num_threads(1)  # small MLPs: the learner's threads would fight the env runners
    hp = hyperparams(args.multi_agent, args.hparams)
    if args.num_envs_per_env_runner is not None:
        hp["num_envs_per_env_runner"] = args.num_envs_per_env_runner
    if args.reward is not None:
        hp["reward"] = args.reward
    total = hp["total_timesteps"] = int(args.total_timesteps or hp["total_timesteps"])
    # A batch no larger than the run (tiny test budgets), and a whole number of env steps per
    # sub-env, so that every iteration samples exactly train_batch_size env steps.
    n_sub = max(args.num_env_runners, 1) * int(hp["num_envs_per_env_runner"])
    hp["train_batch_size"] = max(n_sub, min(int(hp["train_batch_size"]), total) // n_sub * n_sub)
    # RLlib cuts each module's batch (agent steps) into minibatches, but requires them no larger
    # than the train batch (env steps).
    hp["minibatch_size"] = min(int(hp["minibatch_size"]), hp["train_batch_size"])
    mode = "multi" if args.multi_agent else "single"
    out = args.out or Path("runs") / f"rllib-{args.env.split('/')[-1]}-{mode}-s{args.seed}"
    out.mkdir(parents=True, exist_ok=True)
    module_id = MODULE_ID if args.multi_agent else SINGLE_MODULE_ID
    print(f"== {args.env}: RLlib PPO, {mode}-agent, {total} env steps on "
          f"{args.num_env_runners} env runner(s) x {hp['num_envs_per_env_runner']} envs, seed "
          f"{args.seed} -> {out}")

    # -- 1. the analytic controllers: the paper's gains, and gains tuned for this reward
    from agents.evaluation.comparison import run_comparison
    from agents.evaluation.episodes import make_eval_env
    from agents.evaluation.policies import analytic_policies
    from agents.evaluation.tuning import tune_gains

    if args.tuned_gains is not None:
        tuned = {"env_id": args.env, **args.tuned_gains}
    else:
        t0 = time.perf_counter()
        tuned = tune_gains(args.env, args.env_kwargs or None)
        print(f"tuned gains: k_c = {tuned['kc']:g}, k_v = {tuned['kv']:g} "
              f"({time.perf_counter() - t0:.1f} s)")
    validation = Validation(args.env, args.val_episodes, tuned, args.env_kwargs or None,
                            args.multi_agent)

    # -- 2. PPO with RLlib
    started = start_ray(args.address, args.num_env_runners)
    try:
        if args.multi_agent:
            register_rod_env()
        config = build_config(args.env, multi_agent=args.multi_agent,
                              num_env_runners=args.num_env_runners, seed=args.seed, hp=hp,
                              env_kwargs=args.env_kwargs)
        algo = config.build_algo()
        eval_every = args.eval_every or max(total // 10, hp["train_batch_size"])
        steps, next_eval, iterations = 0, eval_every, 0
        t0 = time.perf_counter()
        validation(algo.get_module(module_id), 0, 0.0)  # the untrained policy: the curve's start
        validating = time.perf_counter() - t0
        while steps < total:
            result = algo.train()
            steps, iterations = env_steps(result), iterations + 1
            if steps >= next_eval or steps >= total:
                t1 = time.perf_counter()  # training time excludes the validations
                point = validation(algo.get_module(module_id), steps, t1 - t0 - validating)
                point.update(diagnostics(result, module_id))
                validating += time.perf_counter() - t1
                next_eval += eval_every
                print(f"{steps:>9d} env steps {point['wall_time_s']:7.0f} s  validation RMS "
                      f"{point['rms_edge_error']:.4f} m (paper gains "
                      f"{validation.baselines['baseline']:.4f}, tuned "
                      f"{validation.baselines.get('baseline_tuned', float('nan')):.4f})  "
                      + "  ".join(f"{k} {v:g}" for k, v in point.items()
                                  if k not in ("timesteps", "wall_time_s", "rms_edge_error")),
                      flush=True)
        train_seconds = time.perf_counter() - t0 - validating
        save_module(algo, module_id, out / CHECKPOINT_DIR)  # the module, not the Algorithm
        algo.stop()
    finally:
        if started:
            ray.shutdown()

    # -- 3. what evaluation needs: rllib.json beside the checkpoint
    command = portable_command(sys.argv[1:] if argv is None else argv, out)
    meta = {"env_id": args.env, "multi_agent": args.multi_agent, "module_id": module_id,
            "checkpoint": CHECKPOINT_DIR, "env_kwargs": args.env_kwargs,
            "tuned_gains": tuned, "seed": args.seed, "command": command,
            "settings": {"num_env_runners": args.num_env_runners, **hp,
                         "address": "given" if args.address else None},
            "env_steps": steps, "iterations": iterations,
            "wall_time_s": round(train_seconds, 1), "validation_s": round(validating, 1),
            "env_steps_per_s": round(steps / train_seconds, 1),
            # RLlib's smoothed seconds per iteration: sampling vs the learner's update
            "iteration_timers_s": {k: round(float(v), 3) for k, v in result.get("timers", {})
                                   .items() if k in ("env_runner_sampling_timer",
                                                     "learner_update_timer", "synch_weights")},
            "machine": machine(),
            "learning_curve": {"points": validation.points, "baselines": validation.baselines,
                               "episodes": args.val_episodes, "seed": VALIDATION_SEED}}
    (out / META_FILE).write_text(json.dumps(meta, indent=2))

    # -- 4. the fair comparison on held-out episodes of the raw env
    # (agents/evaluation/comparison.py)
    from agents.evaluation import report

    policies = {"ppo": RLlibPolicy.load(out, args.env, args.env_kwargs),
                **analytic_policies(make_eval_env(args.env, 1, args.env_kwargs or None), tuned)}
    report_meta = {"tuned_gains": tuned,
                   "training": {"library": "rllib", "multi_agent": args.multi_agent,
                                "total_timesteps": total, "env_steps": steps,
                                "seed": args.seed, "wall_time_s": round(train_seconds, 1),
                                "settings": meta["settings"],
                                "checkpoint": portable_path(out / CHECKPOINT_DIR, out)},
                   "machine": meta["machine"], "learning_curve": meta["learning_curve"]}
    summary = run_comparison(args.env, policies, out, episodes=args.episodes, seed=EVAL_SEED,
                             meta=report_meta, gifs=args.gifs,
                             env_kwargs=args.env_kwargs or None)
    report.learning_curve(validation.points, validation.baselines, out / "learning_curve.png")
    ppo, base, tuned_rms = (summary[k]["rms_edge_error"]["mean"]
                            for k in ("ppo", "baseline", "baseline_tuned"))
    print(f"\ntrained {steps} env steps in {train_seconds:.0f} s ({steps / train_seconds:.0f} "
          f"env steps/s); on {args.episodes} held-out episodes per policy: RMS edge error RLlib "
          f"PPO {ppo:.4f} m, paper gains {base:.4f} m, tuned gains {tuned_rms:.4f} m -> RLlib "
          f"PPO is {'better' if ppo < base else 'worse'} than the paper's gains and "
          f"{'better' if ppo < tuned_rms else 'worse'} than the tuned gains.")
    print(f"artifacts in {out}/ (report.md, report.json, {META_FILE}, {CHECKPOINT_DIR}/, ...)")
    return summary


if __name__ == "__main__":
    main()
