"""PPO-Lagrangian: PPO under a constraint on the expected episode cost, as OmniSafe's PPOLag.

The constrained problem (Altman's CMDP; Ray, Achiam & Amodei 2019, "Benchmarking Safe Exploration
in Deep RL", the Safety-Gym paper; OmniSafe, Ji et al. 2024, JMLR 25(285)) is

    max_θ J_R(π_θ)   subject to   J_C(π_θ) = E[Σ_t c_t] ≤ d,

with c_t = ``info["cost"]`` (1 for a control period with any contact, :mod:`sar_gym.wrappers`)
and d = ``cost_limit``. Its Lagrangian max_θ min_{λ≥0} J_R − λ (J_C − d) is solved by
alternating, once per rollout (OmniSafe's ``PPOLag._update``):

1. **the multiplier** (OmniSafe ``omnisafe/common/lagrange.py``, ``Lagrange``): one step of Adam
   (lr ``lambda_lr``) on the loss −λ (Ĵ_C − d), i.e. λ ← λ + η (Ĵ_C − d) before Adam's scaling,
   then λ is clamped to [0, ``lagrangian_upper_bound``] (no upper bound by default). Ĵ_C is the
   mean cost of the last ``ep_cost_window`` finished episodes (OmniSafe's ``Metrics/EpCost``,
   a window of ``logger_cfgs.window_lens`` = 100 episodes); before any episode has finished λ
   is left as it is (OmniSafe asserts there is one);
2. **the policy**, PPO's clipped surrogate on the advantage (OmniSafe
   ``PPOLag._compute_adv_surrogate``) A = (Â_R − λ Ā_C) / (1 + λ), where A_R and A_C are
   GAE(λ) advantages of the reward and of the cost, each from its own critic (V_R: the policy's
   value head; V_C: :attr:`CostCriticMixin.cost_critic`, a network of its own with its own
   value loss on the cost's TD(λ) returns), Â_R is A_R standardised over the rollout and Ā_C is
   A_C centred (OmniSafe's ``standardized_rew_adv`` and ``standardized_cost_adv``).

OmniSafe's defaults (``configs/on-policy/PPOLag.yaml``) are kept: ``lagrangian_multiplier_init``
0.001, ``lambda_lr`` 0.035, Adam, ``cost_gamma`` = γ and ``cost_gae_lambda`` = GAE λ (0.99 and
0.95 there). OmniSafe's (and Safety-Gymnasium's) cost limit, 25, is for 1000-step episodes;
:func:`default_cost_limit` scales it to the task's episode length (the same cost per step, as
``agents.study`` does): 12.5 for sar_gym's 500-step episodes (:data:`DEFAULT_COST_LIMIT`).

Where this differs from OmniSafe, and why:

- SB3's PPO standardises the advantage per minibatch (``normalize_advantage``), not once over
  the rollout. The buffer is given A' = A_R − λ (σ_R + 1e-8) Ā_C (σ_R: A_R's standard
  deviation over the rollout), an increasing affine map of OmniSafe's A, so the per-minibatch
  standardisation turns both into the same numbers: the (1 + λ) scaling is absorbed there, as
  plain PPO's scale is. With ``normalize_advantage=False`` the buffer gets
  (A_R − λ Ā_C) / (1 + λ) as it is. At λ = 0 the reward advantage is left untouched, so
  training is plain PPO's, bit for bit (``tests/test_lagrangian.py``).
- The cost critic is a second instance of the policy's own network class, of which only the
  value path is used and trained (MSE on the cost returns, as many epochs and the same
  minibatch size as PPO's, gradients clipped at ``max_grad_norm``, Adam); its minibatches are
  drawn from a generator of its own so that the actor's and critic's updates draw the same
  random numbers as plain PPO's. OmniSafe's critic L2 term (``critic_norm_coef``) is not used,
  as SB3's reward critic has none.
- The cost critic, λ and their Adam moments live in the policy (:class:`CostActorCriticPolicy`,
  and :class:`CostRodPolicy` for ``--policy rod``): their parameters in the policy's state, their
  optimiser state as two more parameter groups of the policy's optimiser. A model saved by
  :class:`PPOLagrangian` therefore loads with plain ``PPO.load`` too (as the evaluation does:
  it acts as the trained policy), and ``PPOLagrangian.load`` gets λ, the cost critic and the
  episode-cost window back. The cost critic's group follows the policy's learning-rate schedule
  (OmniSafe: the same 3e-4); λ's group keeps ``lambda_lr``.

The logger gets ``rollout/ep_cost_mean`` (Ĵ_C), ``train/lagrangian_multiplier`` (λ after the
update), ``train/cost_value_loss`` and ``train/cost_explained_variance``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.utils import explained_variance, obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv
from torch import nn
from torch.nn import functional as F

from agents.training.rod_policy import RodPolicy

__all__ = ["DEFAULT_COST_LIMIT", "CostActorCriticPolicy", "CostCriticMixin", "CostRodPolicy",
           "CostRolloutBuffer", "LagrangianSettings", "PPOLagrangian", "as_lagrangian",
           "default_cost_limit", "episode_costs"]

SAFETY_GYM_COST_LIMIT, SAFETY_GYM_EPISODE_STEPS = 25.0, 1000


def default_cost_limit(max_episode_steps: int) -> float:
    """25 (Safety-Gymnasium's and OmniSafe's cost limit) × max_episode_steps / 1000."""
    return SAFETY_GYM_COST_LIMIT * max_episode_steps / SAFETY_GYM_EPISODE_STEPS


DEFAULT_COST_LIMIT = default_cost_limit(500)  # a 10 s episode at dt = 0.02 s
# OmniSafe's PPOLag.yaml lagrange_cfgs
LAGRANGIAN_MULTIPLIER_INIT = 0.001
LAMBDA_LR = 0.035
EP_COST_WINDOW = 100  # OmniSafe's logger_cfgs.window_lens
COST_GROUP, LAMBDA_GROUP = 1, 2  # the policy optimiser's parameter groups after the policy's
TORCH_ADAM_EPS = 1e-8  # OmniSafe's optimisers are torch's Adam with its defaults
NO_COST = ("ppo_lagrangian needs the env's info['cost']: make the env with collisions='cost' "
           "(the sar_gym/Safe* ids have it; elsewhere pass --env-kwargs "
           "'{\"collisions\": \"cost\"}')")


@dataclass(frozen=True)
class LagrangianSettings:
    """The Lagrangian's settings (OmniSafe's ``lagrange_cfgs`` names).

    Attributes:
        cost_limit: d, the allowed expected episode cost (>= 0).
        lagrangian_multiplier_init: λ's initial value (>= 0).
        lambda_lr: Adam's learning rate for λ (>= 0; 0 keeps λ fixed: a fixed penalty on the
            cost advantage).
        lagrangian_upper_bound: λ's upper clamp; None: none.
        ep_cost_window: how many of the last finished episodes Ĵ_C averages.
    """

    cost_limit: float = DEFAULT_COST_LIMIT
    lagrangian_multiplier_init: float = LAGRANGIAN_MULTIPLIER_INIT
    lambda_lr: float = LAMBDA_LR
    lagrangian_upper_bound: float | None = None
    ep_cost_window: int = EP_COST_WINDOW

    def __post_init__(self) -> None:
        for name in ("cost_limit", "lagrangian_multiplier_init", "lambda_lr",
                     "lagrangian_upper_bound"):
            v = getattr(self, name)
            if v is None and name == "lagrangian_upper_bound":
                continue
            if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer) \
                    or not math.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, name, float(v))
        w = self.ep_cost_window
        if isinstance(w, bool) or not isinstance(w, int | np.integer) or w < 1:
            raise ValueError(f"ep_cost_window must be an integer >= 1, got {w!r}")
        ub = self.lagrangian_upper_bound
        if ub is not None and ub < self.lagrangian_multiplier_init:
            raise ValueError(f"lagrangian_upper_bound ({ub}) must be >= "
                             f"lagrangian_multiplier_init ({self.lagrangian_multiplier_init})")

    def kwargs(self) -> dict[str, Any]:
        """:class:`PPOLagrangian`'s keyword arguments."""
        return asdict(self)


# -- the policy: actor, reward critic, cost critic and λ -------------------------------------


class CostCriticMixin:
    """Adds to an SB3 actor-critic policy class a cost critic V_C (:attr:`cost_critic`, a second
    instance of :attr:`critic_class` of which only :meth:`predict_cost_values` is used) and the
    Lagrange multiplier λ (:attr:`lagrangian_multiplier`), with their Adam moments as parameter
    groups :data:`COST_GROUP` and :data:`LAMBDA_GROUP` of the policy's optimiser.

    The cost critic is initialised on a fork of torch's generator, so the policy's own networks
    and every later draw are those of the plain policy with the same seed.
    """

    critic_class: type[ActorCriticPolicy]

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space,
                 lr_schedule: Callable[[float], float], **kwargs: Any) -> None:
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)
        if not isinstance(self.optimizer, th.optim.Adam):
            raise ValueError("ppo_lagrangian updates λ with Adam, as OmniSafe's PPOLag, in the "
                             "policy's optimiser: optimizer_class must be torch.optim.Adam, got "
                             f"{type(self.optimizer).__name__}")
        with th.random.fork_rng(devices=[]):
            critic = self.critic_class(observation_space, action_space, lr_schedule, **kwargs)
        del critic.optimizer  # trained through this policy's optimiser
        self.cost_critic = critic
        self.lagrangian_multiplier = nn.Parameter(th.zeros(()), requires_grad=True)
        self.optimizer.add_param_group({"params": list(critic.parameters()), "lr": lr_schedule(1),
                                        "eps": TORCH_ADAM_EPS})
        self.optimizer.add_param_group({"params": [self.lagrangian_multiplier],
                                        "lr": LAMBDA_LR, "eps": TORCH_ADAM_EPS})

    def predict_cost_values(self, obs: th.Tensor) -> th.Tensor:
        """V_C(obs), (B, 1)."""
        return self.cost_critic.predict_values(obs)

    def policy_parameters(self) -> list[nn.Parameter]:
        """The parameters of the plain policy (actor and reward critic): group 0."""
        return list(self.optimizer.param_groups[0]["params"])


class CostActorCriticPolicy(CostCriticMixin, ActorCriticPolicy):
    """SB3's ``MlpPolicy`` with a cost critic and λ (:class:`CostCriticMixin`)."""

    critic_class = ActorCriticPolicy


class CostRodPolicy(CostCriticMixin, RodPolicy):
    """:class:`~agents.training.rod_policy.RodPolicy` (one network per rod) with a per-rod cost
    critic and λ (:class:`CostCriticMixin`); it acts on any tree as RodPolicy does."""

    critic_class = RodPolicy


def cost_policy(policy: str | type) -> type[CostCriticMixin]:
    """The cost-critic counterpart of an SB3 policy name or class: ``"MlpPolicy"`` or
    ActorCriticPolicy -> :class:`CostActorCriticPolicy`, RodPolicy ->
    :class:`CostRodPolicy`; one already with a cost critic as it is.

    Raises:
        ValueError: for any other policy.
    """
    if isinstance(policy, type) and issubclass(policy, CostCriticMixin):
        return policy
    if policy in ("MlpPolicy", ActorCriticPolicy):
        return CostActorCriticPolicy
    if policy is RodPolicy:
        return CostRodPolicy
    raise ValueError(f"ppo_lagrangian has a cost critic for 'MlpPolicy' and RodPolicy only, got "
                     f"{policy!r}")


# -- the rollout buffer with costs --------------------------------------------------------------


class CostRolloutBuffer(RolloutBuffer):
    """SB3's RolloutBuffer with the cost's arrays beside the reward's: ``costs`` (with the
    timeout bootstrap γ_C V_C(s_T) added, as SB3 does for the reward), ``cost_values``,
    ``cost_advantages`` (GAE) and ``cost_returns`` (TD(λ) targets), all (n_steps, n_envs).
    PPO's minibatches (:meth:`get`) are the reward's, as they are.

    Args:
        cost_gamma, cost_gae_lambda: the cost's discount and GAE λ (OmniSafe's ``cost_gamma``
            and ``lam_c``).
        Others: as for RolloutBuffer.
    """

    def __init__(self, buffer_size: int, observation_space: spaces.Space,
                 action_space: spaces.Space, device: th.device | str = "auto",
                 gae_lambda: float = 1, gamma: float = 0.99, n_envs: int = 1,
                 cost_gamma: float = 0.99, cost_gae_lambda: float = 0.95) -> None:
        self.cost_gamma, self.cost_gae_lambda = float(cost_gamma), float(cost_gae_lambda)
        super().__init__(buffer_size, observation_space, action_space, device, gae_lambda,
                         gamma, n_envs)

    def reset(self) -> None:
        shape = (self.buffer_size, self.n_envs)
        self.costs = np.zeros(shape, dtype=np.float32)
        self.cost_values = np.zeros(shape, dtype=np.float32)
        self.cost_advantages = np.zeros(shape, dtype=np.float32)
        self.cost_returns = np.zeros(shape, dtype=np.float32)
        super().reset()

    def add_costs(self, costs: np.ndarray, cost_values: th.Tensor) -> None:
        """The costs and V_C of the step that :meth:`add` is about to store (at ``pos``)."""
        self.costs[self.pos] = np.asarray(costs, dtype=np.float32)
        self.cost_values[self.pos] = cost_values.clone().cpu().numpy().flatten()

    def compute_cost_returns_and_advantage(self, last_cost_values: th.Tensor,
                                           dones: np.ndarray) -> None:
        """GAE(λ_C) of the cost and its TD(λ_C) returns, as SB3's
        ``compute_returns_and_advantage`` for the reward (same episode boundaries)."""
        last = last_cost_values.clone().cpu().numpy().flatten()
        gae = np.zeros(self.n_envs, dtype=np.float32)
        for step in reversed(range(self.buffer_size)):
            if step == self.buffer_size - 1:
                non_terminal = 1.0 - dones.astype(np.float32)
                next_values = last
            else:
                non_terminal = 1.0 - self.episode_starts[step + 1]
                next_values = self.cost_values[step + 1]
            delta = (self.costs[step] + self.cost_gamma * next_values * non_terminal
                     - self.cost_values[step])
            gae = delta + self.cost_gamma * self.cost_gae_lambda * non_terminal * gae
            self.cost_advantages[step] = gae
        self.cost_returns = self.cost_advantages + self.cost_values


# -- the algorithm --------------------------------------------------------------------------------


def episode_costs(infos: list[dict[str, Any]]) -> np.ndarray:
    """(B,) float64 ``info["cost"]`` of an SB3 VecEnv step.

    Raises:
        ValueError: an info without ``"cost"`` (collisions off), saying how to turn it on.
    """
    try:
        return np.array([float(info["cost"]) for info in infos], dtype=np.float64)
    except KeyError as e:
        raise ValueError(NO_COST) from e


class _CostTap:
    """The training env as PPOLagrangian's rollout sees it: each step also stores V_C of the
    observation acted on and the step's cost (with the timeout bootstrap) in the buffer, at the
    index SB3's ``add`` is about to fill, and tallies the episode costs."""

    def __init__(self, env: VecEnv, model: PPOLagrangian, buffer: CostRolloutBuffer) -> None:
        self.env, self.model, self.buffer = env, model, buffer
        self.num_envs = env.num_envs

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def step(self, actions: np.ndarray) -> Any:
        m = self.model
        with th.no_grad():
            cost_values = m.policy.predict_cost_values(obs_as_tensor(m._last_obs, m.device))
        new_obs, rewards, dones, infos = self.env.step(actions)
        raw = episode_costs(infos)
        running = m._ep_cost_running
        if running is None or running.shape != raw.shape:
            running = m._ep_cost_running = np.zeros_like(raw)
        running += raw
        costs = raw.astype(np.float32)
        for idx, done in enumerate(dones):
            if not done:
                continue
            m.ep_costs.append(float(running[idx]))
            running[idx] = 0.0
            terminal = infos[idx].get("terminal_observation")
            if terminal is not None and infos[idx].get("TimeLimit.truncated", False):
                with th.no_grad():
                    v = m.policy.predict_cost_values(m.policy.obs_to_tensor(terminal)[0])
                costs[idx] += m.cost_gamma * v.item()
        self.buffer.add_costs(costs, cost_values)
        return new_obs, rewards, dones, infos


class PPOLagrangian(PPO):
    """SB3 PPO with a Lagrange multiplier on the expected episode cost (the module docstring):
    OmniSafe's PPOLag on SB3's PPO, for any SB3 VecEnv whose infos carry ``"cost"`` (sar_gym's
    ``SB3VecEnv`` with ``collisions="cost"``, through ``train.py --variant ppo_lagrangian``).

    Args:
        policy: ``"MlpPolicy"``, RodPolicy, or a :class:`CostCriticMixin` policy class.
        env: the training VecEnv.
        cost_limit, lagrangian_multiplier_init, lambda_lr, lagrangian_upper_bound,
            ep_cost_window: as :class:`LagrangianSettings`.
        cost_gamma, cost_gae_lambda: the cost's discount and GAE λ; None: PPO's ``gamma`` and
            ``gae_lambda``.
        **kwargs: as for SB3's PPO (not ``rollout_buffer_class``).

    Raises:
        ValueError: bad settings; at the first rollout, an env without ``info["cost"]``.
    """

    def __init__(self, policy: str | type, env: VecEnv | str | None,
                 cost_limit: float = DEFAULT_COST_LIMIT,
                 lagrangian_multiplier_init: float = LAGRANGIAN_MULTIPLIER_INIT,
                 lambda_lr: float = LAMBDA_LR, lagrangian_upper_bound: float | None = None,
                 ep_cost_window: int = EP_COST_WINDOW, cost_gamma: float | None = None,
                 cost_gae_lambda: float | None = None, **kwargs: Any) -> None:
        s = LagrangianSettings(cost_limit, lagrangian_multiplier_init, lambda_lr,
                               lagrangian_upper_bound, ep_cost_window)
        self.cost_limit, self.lambda_lr = s.cost_limit, s.lambda_lr
        self.lagrangian_multiplier_init = s.lagrangian_multiplier_init
        self.lagrangian_upper_bound = s.lagrangian_upper_bound
        self.ep_cost_window = s.ep_cost_window
        self.cost_gamma = float(kwargs.get("gamma", 0.99) if cost_gamma is None else cost_gamma)
        lam_c = kwargs.get("gae_lambda", 0.95) if cost_gae_lambda is None else cost_gae_lambda
        for name, v in (("cost_gamma", self.cost_gamma), ("cost_gae_lambda", lam_c)):
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v!r}")
        if kwargs.get("rollout_buffer_class") not in (None, CostRolloutBuffer):
            raise ValueError("PPOLagrangian keeps its costs in CostRolloutBuffer; "
                             "rollout_buffer_class cannot be set")
        kwargs["rollout_buffer_class"] = CostRolloutBuffer
        kwargs["rollout_buffer_kwargs"] = {**(kwargs.get("rollout_buffer_kwargs") or {}),
                                           "cost_gamma": self.cost_gamma,
                                           "cost_gae_lambda": float(lam_c)}
        self.ep_costs: deque[float] = deque(maxlen=self.ep_cost_window)
        self._ep_cost_running: np.ndarray | None = None
        # the cost critic's minibatches: a generator of its own, so PPO's draws are plain PPO's
        self._cost_rng = np.random.default_rng(kwargs.get("seed"))
        if isinstance(policy, str) or (isinstance(policy, type)
                                       and not issubclass(policy, CostCriticMixin)):
            policy = cost_policy(policy)
        super().__init__(policy, env, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        if not isinstance(self.policy, CostCriticMixin):
            raise ValueError(f"PPOLagrangian needs a policy with a cost critic "
                             f"(CostCriticMixin), got {type(self.policy).__name__}")
        with th.no_grad():  # OmniSafe: max(init, 0); a loaded model's value comes after this
            self.policy.lagrangian_multiplier.fill_(max(self.lagrangian_multiplier_init, 0.0))

    @property
    def lagrangian_multiplier(self) -> float:
        """λ now."""
        return float(self.policy.lagrangian_multiplier.item())

    @property
    def ep_cost_mean(self) -> float | None:
        """Ĵ_C: the mean cost of the last ``ep_cost_window`` finished episodes (None: none)."""
        return float(np.mean(self.ep_costs)) if self.ep_costs else None

    # -- rollout --------------------------------------------------------------------------------
    def collect_rollouts(self, env: VecEnv, callback: BaseCallback,
                         rollout_buffer: RolloutBuffer, n_rollout_steps: int) -> bool:
        """SB3's rollout, the costs and V_C stored beside it (:class:`_CostTap`), then the cost's
        GAE."""
        assert isinstance(rollout_buffer, CostRolloutBuffer)
        if not super().collect_rollouts(_CostTap(env, self, rollout_buffer), callback,
                                        rollout_buffer, n_rollout_steps):
            return False
        with th.no_grad():
            last = self.policy.predict_cost_values(obs_as_tensor(self._last_obs, self.device))
        rollout_buffer.compute_cost_returns_and_advantage(last, self._last_episode_starts)
        if self.ep_costs:
            self.logger.record("rollout/ep_cost_mean", self.ep_cost_mean)
        return True

    # -- update ---------------------------------------------------------------------------------
    def update_lagrange_multiplier(self) -> float:
        """One Adam step on −λ (Ĵ_C − d), then λ clamped to [0, upper bound] (OmniSafe's
        ``Lagrange.update_lagrange_multiplier``); no step before any episode has finished.
        Returns λ."""
        jc = self.ep_cost_mean
        lam = self.policy.lagrangian_multiplier
        if jc is not None:
            opt = self.policy.optimizer
            opt.param_groups[LAMBDA_GROUP]["lr"] = self.lambda_lr
            opt.zero_grad()
            (-lam * (jc - self.cost_limit)).backward()
            opt.step()  # only λ has a gradient
            opt.zero_grad()
            with th.no_grad():
                lam.clamp_(0.0, self.lagrangian_upper_bound)
        return self.lagrangian_multiplier

    def _train_cost_critic(self) -> None:
        """V_C's value loss on the cost returns: n_epochs passes of batch_size minibatches."""
        buf = self.rollout_buffer
        obs = buf.swap_and_flatten(buf.observations)
        targets = buf.swap_and_flatten(buf.cost_returns).flatten()
        critic = self.policy.cost_critic
        opt = self.policy.optimizer
        n = obs.shape[0]
        batch = self.batch_size or n
        losses = []
        for _ in range(self.n_epochs):
            order = self._cost_rng.permutation(n)
            for start in range(0, n, batch):
                idx = order[start:start + batch]
                pred = self.policy.predict_cost_values(buf.to_torch(obs[idx])).flatten()
                loss = F.mse_loss(buf.to_torch(targets[idx]), pred)
                opt.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(critic.parameters(), self.max_grad_norm)
                opt.step()  # only the cost critic has gradients
                losses.append(loss.item())
        opt.zero_grad()
        self.logger.record("train/cost_value_loss", float(np.mean(losses)))
        self.logger.record("train/cost_explained_variance", float(explained_variance(
            buf.cost_values.flatten(), buf.cost_returns.flatten())))

    def _surrogate_advantages(self, lam: float) -> None:
        """The buffer's advantages -> the Lagrangian surrogate's (the module docstring); left as
        they are at λ = 0."""
        if lam == 0.0:
            return
        buf = self.rollout_buffer
        a_r = buf.advantages
        a_c = buf.cost_advantages - buf.cost_advantages.mean()
        if self.normalize_advantage:
            a = a_r - lam * (a_r.std() + 1e-8) * a_c
        else:
            a = (a_r - lam * a_c) / (1.0 + lam)
        buf.advantages = a.astype(np.float32)

    def train(self) -> None:
        """λ first (from the rollout just collected), then V_C, then PPO's epochs on the
        surrogate advantage, as OmniSafe's ``PPOLag._update``."""
        self.policy.set_training_mode(True)
        lam = self.update_lagrange_multiplier()
        # the cost critic's lr follows the policy's schedule (SB3 sets every group's in train)
        self._update_learning_rate(self.policy.optimizer)
        self._train_cost_critic()
        self._surrogate_advantages(lam)
        super().train()
        self.logger.record("train/lagrangian_multiplier", lam)


def as_lagrangian(model: PPO) -> PPOLagrangian:
    """A :class:`PPOLagrangian` zip loaded by plain ``PPO.load`` (as :mod:`agents.training.resume`
    does), as the PPOLagrangian it was saved as: ``PPO.load`` restores every attribute (the
    settings, the episode-cost window, the cost generator) and the policy with its cost critic and
    λ, so only the class is missing. A PPOLagrangian is returned as it is.

    Raises:
        ValueError: a model that was not saved by PPOLagrangian.
    """
    if isinstance(model, PPOLagrangian):
        return model
    needed = ("cost_limit", "lambda_lr", "ep_costs", "_cost_rng", "cost_gamma")
    if not (type(model) is PPO and isinstance(model.policy, CostCriticMixin)
            and all(hasattr(model, k) for k in needed)):
        raise ValueError(f"{type(model).__name__} with a {type(model.policy).__name__} was not "
                         "saved by PPOLagrangian (no cost critic or Lagrangian settings)")
    model.__class__ = PPOLagrangian
    return model
