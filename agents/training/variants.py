"""The policies a study compares: six learned variants and three analytic ones (on joint
torques three others, and a fourth on Reorient).

| variant | what it is |
|---|---|
| ``ppo`` | plain PPO from scratch (``hyperparams/ppo.yml`` without ``env_wrapper``) |
| ``ppo_residual`` | the paper's law + a learned correction (:mod:`agents.training.residual`) |
| ``ppo_robust`` | plain PPO trained under :data:`ROBUST_TRAINING` (domain randomisation) |
| ``ppo_lagrangian`` | PPO under the constraint episode cost <= ``cost_limit``, a Lagrange |
| | multiplier as OmniSafe's PPOLag (:mod:`agents.training.lagrangian`); needs an env with costs |
| ``ppo_shielded`` | plain PPO acting through the CBF-QP filter, in training and evaluation |
| | (:class:`sar_gym.safety_filter.SafetyShield`, the filter's defaults: :data:`SHIELD`) |
| ``ppo_balanced`` | plain PPO whose action an LQR replaces near a held upright, in evaluation: |
| | PPO swings up, the LQR holds (:mod:`agents.training.balance`, |
| | :class:`sar_gym.balance.UprightBalance`; SwingUp-v0, a planar pinned root: :data:`BALANCE`) |
| ``baseline`` | the paper's controller with the paper's gains |
| ``baseline_tuned`` | the paper's controller, gains tuned for the reward |
| | (:mod:`agents.evaluation.tuning`) |
| ``safety_filter`` | the CBF-QP filter around the paper's law, where the env checks collisions |
| | (:class:`sar_gym.safety_filter.SafetyFilter`, |
| | :func:`agents.evaluation.policies.analytic_policies`) |
| ``torque_mapped`` | on joint torques (issue 22), in place of ``baseline``: the paper's law |
| | mapped onto the motors (:class:`sar_gym.torque_control.TorqueMappedController`), paper gains |
| ``torque_mapped_tuned`` | on joint torques, for ``baseline_tuned``: the same, tuned gains |
| ``computed_torque`` | on joint torques at a pinned or railed root: inverse dynamics |
| | (:class:`sar_gym.torque_control.ComputedTorqueController`), tuned gains |
| ``shape_cycle`` | on Reorient: the hand-made loop of shapes, tracked by a joint PD |
| | (:class:`sar_gym.shape_cycle.ShapeCycleController`), a time-varying law |
| ``shape_cycle_feedback`` | on Reorient: the same loop closed on the turn, scaled as it runs by |
| | the turn error it would end with (``feedback``; it ends within 0.1 mm) |

Every variant is evaluated on the same nominal (or preset) episodes; ``ppo_robust`` differs from
``ppo`` only in its training env's kwargs. On an env that checks collisions (issue 20: a
``sar_gym/Safe*`` id, or ``collisions="cost"``) every learned variant but ``ppo_lagrangian``
trains on r − w c, the cost penalty of :class:`agents.training.ppo.PPOConfig` (``cost_penalty``,
default :data:`agents.training.ppo.DEFAULT_COST_PENALTY`; ``train.py --cost-penalty``);
``ppo_lagrangian`` weighs the cost with its multiplier instead (``train.py --cost-limit``).

:func:`variant_setup` turns a variant name into what ``train.py`` trains: a PPO config and the
training env's kwargs. A trial of a study is a pure function of (env, variant, seed, config).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from agents.training.lagrangian import DEFAULT_COST_LIMIT, LagrangianSettings
from agents.training.ppo import PPOConfig
from agents.training.residual import ResidualSettings

LEARNED = ("ppo", "ppo_residual", "ppo_robust", "ppo_lagrangian", "ppo_shielded",
           "ppo_balanced")
ANALYTIC = ("baseline", "baseline_tuned", "safety_filter")  # safety_filter: with collisions on
# on joint torques (agents.evaluation.policies.analytic_names); computed_torque: a held root only
TORQUE_ANALYTIC = ("torque_mapped", "torque_mapped_tuned", "computed_torque", "shape_cycle",
                   "shape_cycle_feedback")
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
# ... and where an env's own differ: on Reorient-v0 the correction rides on the tuned mapped law
# (torque_mapped_tuned, at the gains its study tuned: results/study-Reorient-v0), which already
# turns the chain in a third of the episodes; on the paper's gains the law turns it in none, and
# PPO then has to learn the cycle itself (measured, issue 22: 56-70 mm at 300k steps on the tuned
# law, P(improvement) 0.90-0.93, against 107 mm on the paper's). A gate (0.1) with a learning
# rate decaying over 600k steps lifted the weakest seed (0.70 to 0.80) but lowered the study's
# P from 0.83 to 0.77 (5 seeds each): not used. Training on the RMS edge error itself (linear,
# not squared) moved single seeds both ways (0.70 to 0.80, 0.90 to 0.40): not used either. (All
# measured before the kernel restored the angular momentum; the committed study, after: 0.73.)
# After it, on the weakest seed (2, 0.67): a clock in the observation (t/T, and sin and cos at
# 1 and 2 s: time-varying feedback, which Brockett's obstruction asks for; docs/guides/
# torques.md) 0.43, and 0.37 at 600k; t/T alone at 600k 0.77, as without it; 256-unit layers
# at 600k 0.67; the best-validation checkpoint of 300k 0.63: none used. What helped most: the
# signed orientation error (the mass-weighted best rotation from the reference to the shape)
# appended to the observation, seeds 0-4 at 300k 0.80/0.80/0.77/0.80/0.67 (mean 0.77, against
# 0.72 without it; IQM 44/41/90/88/121 mm); not adopted (it changes Reorient-v0's observation).
RESIDUAL_BY_ENV: dict[str, ResidualSettings] = {
    "sar_gym/Reorient-v0": ResidualSettings(scale=1.0, kc=640.0, kv=80.0),
}
# ppo_shielded's SafetyShield kwargs: the filter's own defaults (those of safety_filter)
SHIELD: dict[str, Any] = {}
# ppo_balanced's catch: sar_gym.balance's defaults (the LQR's weights, CATCH_LEVEL), in
# evaluation only (agents/training/balance.py says why). Why it is there (issue 22): SwingUp-v0's
# PPO, trained 1M-3M steps with any of the settings tried (the torques guide), swings up and
# whirls through the top, but holds in no episode.
BALANCE: dict[str, Any] = {}


def variant_name(cfg: PPOConfig) -> str:
    """The variant a config trains: ``ppo_lagrangian``, ``ppo_shielded`` or ``ppo_balanced``
    where it has their settings, ``ppo_residual`` with an ``env_wrapper``, else ``ppo``."""
    if cfg.lagrangian is not None:
        return "ppo_lagrangian"
    if cfg.shield is not None:
        return "ppo_shielded"
    if cfg.balance is not None:
        return "ppo_balanced"
    return "ppo_residual" if cfg.residual is not None else "ppo"


def variant_setup(cfg: PPOConfig, variant: str | None,
                  env_kwargs: dict[str, Any] | None = None, *, cost_limit: float | None = None,
                  cost_penalty: float | None = None) -> tuple[PPOConfig, dict[str, Any]]:
    """(the PPO config, the training env's kwargs) of ``variant`` on top of ``cfg`` and the
    user's ``env_kwargs`` (task kwargs, used for evaluation too). ``None`` keeps the config as
    it is. ``ppo_residual`` uses the config's residual settings, else the env's in
    :data:`RESIDUAL_BY_ENV`, else :data:`RESIDUAL`;
    ``ppo_lagrangian`` OmniSafe's settings with ``cost_limit`` (None:
    :data:`agents.training.lagrangian.DEFAULT_COST_LIMIT`); ``ppo_shielded`` :data:`SHIELD`;
    ``ppo_balanced`` :data:`BALANCE`.
    ``cost_penalty`` (None: the config's) is the w of r − w c where the env has costs.

    Raises:
        ValueError: on an unknown variant, a ``cost_limit`` for another variant than
            ``ppo_lagrangian``, or a bad cost limit or penalty.
    """
    env_kwargs = dict(env_kwargs or {})
    if cost_limit is not None and variant != "ppo_lagrangian":
        raise ValueError(f"cost_limit is ppo_lagrangian's constraint; variant {variant!r} "
                         "trains without one (its cost is in the reward: cost_penalty)")
    if cost_penalty is not None:
        cfg = dataclasses.replace(cfg, cost_penalty=cost_penalty)
    if variant is None:
        return cfg, env_kwargs
    if variant not in LEARNED:
        raise ValueError(f"unknown variant {variant!r}; the learned variants are {LEARNED}")
    if variant == "ppo_residual":
        residual = cfg.residual or RESIDUAL_BY_ENV.get(cfg.env_id, RESIDUAL)
        return dataclasses.replace(cfg, residual=residual), env_kwargs
    cfg = dataclasses.replace(cfg, residual=None)
    if variant == "ppo_robust":
        return cfg, {**ROBUST_TRAINING, **env_kwargs}
    if variant == "ppo_lagrangian":
        limit = DEFAULT_COST_LIMIT if cost_limit is None else cost_limit
        return dataclasses.replace(cfg, lagrangian=LagrangianSettings(cost_limit=limit)), \
            env_kwargs
    if variant == "ppo_shielded":
        return dataclasses.replace(cfg, shield=dict(SHIELD)), env_kwargs
    if variant == "ppo_balanced":
        return dataclasses.replace(cfg, balance=dict(BALANCE)), env_kwargs
    return cfg, env_kwargs
