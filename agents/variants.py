"""The policies a study compares: three learned variants and two analytic ones.

| variant | what it is |
|---|---|
| ``ppo`` | plain PPO from scratch (``hyperparams/ppo.yml`` without ``env_wrapper``) |
| ``ppo_residual`` | the paper's law + a learned correction (:mod:`agents.residual`) |
| ``ppo_robust`` | plain PPO trained under :data:`ROBUST_TRAINING` (domain randomisation) |
| ``baseline`` | the paper's controller with the paper's gains |
| ``baseline_tuned`` | the paper's controller, gains tuned for the reward (:mod:`agents.tuning`) |

Every variant is evaluated on the same nominal (or preset) episodes; ``ppo_robust`` differs from
``ppo`` only in its training env's kwargs.

:func:`variant_setup` turns a variant name into what ``train.py`` trains: a PPO config and the
training env's kwargs. A trial of a study is a pure function of (env, variant, seed, config).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from agents.ppo import PPOConfig
from agents.residual import ResidualSettings

LEARNED = ("ppo", "ppo_residual", "ppo_robust")
ANALYTIC = ("baseline", "baseline_tuned")
# ppo_robust's training distribution: the disturbances that are drawn per episode or step
# (masses, the uncommunicated leader force, noise, pushes) around the nominal task, milder than
# the `all` preset. Measured on TwoLink at 300k steps (plain PPO's settings): under the whole
# `all` preset PPO learned nothing (5 seeds: IQM 0.128 m nominal, worse than the paper gains'
# 0.039 m under every preset); without its delay and actuator limit it still failed (0.122 m,
# one seed), because a ±30% mass error mis-compensates gravity by more than TwoLink's u_max can
# hold; with these sizes it learns (0.047 m under them at 300k steps, still falling).
ROBUST_TRAINING: dict[str, Any] = {"mass_range": (0.9, 1.1), "leader_feedforward": "none",
                                   "obs_noise": 0.05, "push_force": 1.0, "push_prob": 0.05}
# The residual option's settings when the config names none (those of the committed results).
RESIDUAL = ResidualSettings(scale=1.0)


def variant_name(cfg: PPOConfig) -> str:
    """The variant a config trains as it is: ``ppo_residual`` with an ``env_wrapper``, else
    ``ppo``."""
    return "ppo_residual" if cfg.residual is not None else "ppo"


def variant_setup(cfg: PPOConfig, variant: str | None,
                  env_kwargs: dict[str, Any] | None = None) -> tuple[PPOConfig, dict[str, Any]]:
    """(the PPO config, the training env's kwargs) of ``variant`` on top of ``cfg`` and the
    user's ``env_kwargs`` (task kwargs, used for evaluation too). ``None`` keeps the config as
    it is. ``ppo_residual`` uses the config's residual settings, or :data:`RESIDUAL`.

    Raises:
        ValueError: on an unknown variant.
    """
    env_kwargs = dict(env_kwargs or {})
    if variant is None:
        return cfg, env_kwargs
    if variant not in LEARNED:
        raise ValueError(f"unknown variant {variant!r}; the learned variants are {LEARNED}")
    if variant == "ppo_residual":
        return dataclasses.replace(cfg, residual=cfg.residual or RESIDUAL), env_kwargs
    cfg = dataclasses.replace(cfg, residual=None)
    if variant == "ppo_robust":
        return cfg, {**ROBUST_TRAINING, **env_kwargs}
    return cfg, env_kwargs
