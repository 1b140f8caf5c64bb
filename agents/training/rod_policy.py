"""A per-rod actor-critic policy for SB3 PPO: one shared network per rod, so any tree size works.

Why: the paper's decentralized controller computes each rod's input u_j from that rod and its
upstream node alone, which is what lets it run unchanged on a tree of any size. :class:`RodPolicy`
keeps that structure: every rod is one node of a graph and the same weights act on every node, so
a model trained on a 5-rod tree loads and acts on a 50- or 1000-rod tree (:func:`load_rod_model`),
and its parameter count does not depend on n.

**The observation** is the env's flat rod-major Box with the tree fields (``observe_tree``): rod j
(0-based) owns ``obs[P*j : P*(j+1)]``: direction r_ej/ℓ_j, rate, desired direction, desired rate,
desired acceleration (d numbers each), in space with tangential actions the rod's frame vector
b_j (d numbers, a unit vector ⊥ r̂_j: the env's ``frame`` field), then ``upstream`` (the 1-based
number of the rod whose head is rod j's tail, 0 at the leader, stored as a float) and
``action_scale`` ℓ_j/u_max. So P = 5·d + 2 (12 in the plane, 17 in space with projected actions)
or 6·d + 2 with the frame (20: :func:`rod_width`). n-1 is read from each batch's width, so the same
parameters act on any size. The ``frame`` kwarg says which layout the policy reads (None: the
frame is there exactly in space with tangential actions, 2 numbers per rod).

**The features** are built so that the paper's law u_j = P_j(−k_c e_c − k_v e_v + r̈_d) is
*linear* in them in every mode (the actor's skip path can represent it exactly):

- plane (d = 2): the normalised fields and their tracking errors e_c, e_v (world frame) and every
  vector but the direction in the rod's own frame (r̂_j, n̂_j = r̂_j rotated by +90°);
- space, tangential (``frame``): the env acts along (b_j, r̂_j × b_j), and every vector (the five
  fields, e_c, e_v) enters in the rod's frame (r̂_j, b_j, r̂_j × b_j), so the action components
  u_j·b_j and u_j·(r̂_j × b_j) are linear in the features. Nothing of the world frame enters (no
  world vertical either: gravity does not appear in the paper's u_j), so the action and the value
  are *invariant* under any rotation of the whole scene that turns every vector and every b_j;
- space, projected (no frame): no rod frame can be computed from r̂_j alone — a smooth tangent
  vector field on the sphere would be needed, and the hairy-ball theorem says there is none, so
  any such frame would jump somewhere (and hanging rods sit near the poles of the obvious
  z-based one). The vectors stay in the world frame, plus for each of the other six vectors
  its rotation-invariant radial component v·r̂_j and its tangent part P_j v = v − (v·r̂_j) r̂_j:
  products an MLP would otherwise have to learn, and with them both the unprojected u_j (the env
  projects the 3 numbers itself) and the analytic P_j u_j are linear in the features. Nothing
  here is rotation-equivariant beyond the features themselves: each vector block turns with the
  scene, each scalar stays, but the MLPs are free functions of the world-frame numbers.

The same for the upstream rod (its own features, zeros at the leader); the upstream direction in
this rod's frame (plane: 2 numbers; space with frame: the upstream r̂ and b in this rod's frame, 6
numbers, the relative orientation of the two frames; projected: r̂_j·r̂_up and r̂_j × r̂_up);
``action_scale / SCALE_REF``, a has-upstream flag and log(1 + children).

**The network.** An encoder MLP gives h_j; ``message_rounds`` residual rounds
h_j ← h_j + MLP([h_j, h_parent(j), mean over children h_c]) carry information both ways along the
tree, with gather / ``index_add_`` on one graph of B·(n-1) nodes (O(n), no n×n matrix). The actor's
mean is ``action_j = (action_scale_j / SCALE_REF) · (head(h_j) + skip(x_j))`` (skip: a linear map of
the rod's features, the analytic law's shape), so a change of rod length or u_max rescales the
action exactly; it has k numbers per rod (k = 1 in the plane's tangential mode, 2 in space's on
(b_j, r̂_j × b_j), d projected), and its log-std is one vector of k numbers shared by every rod.
The critic pools h over the rods (mean and max) into an MLP. Actor and critic have their own
trunks unless ``share_trunk``.

**No VecNormalize.** Inputs are scaled by fixed per-field constants (:data:`RATE_SCALE`,
:data:`ACC_SCALE`), the same for every rod. VecNormalize's running statistics are per observation
dimension, i.e. per rod, so they would tie the model to one n: train with ``norm_obs=False``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.distributions import DiagGaussianDistribution, Distribution
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.save_util import load_from_zip_file
from stable_baselines3.common.vec_env import VecEnv, VecNormalize
from torch import nn

__all__ = ["ACC_SCALE", "RATE_SCALE", "SCALE_REF", "RodPolicy", "load_rod_model", "rod_width"]

SCALE_REF = 0.05  # ℓ_j/u_max on every fixed task, where the actor's factor scale/SCALE_REF is 1
RATE_SCALE = 10.0  # rad/s: rates (bounded by omega_max = 50) enter as rate / RATE_SCALE
ACC_SCALE = 100.0  # rad/s²: desired accelerations (usually |.| < 20, at most 2500) / ACC_SCALE
N_FIELDS = 5  # direction, rate, desired direction, desired rate, desired acceleration


def rod_width(dim: int, frame: bool = False) -> int:
    """Numbers per rod in the observation: the five d-vectors, with ``frame`` the rod's frame
    vector b_j (space, tangential actions), then ``upstream`` and ``action_scale``."""
    return N_FIELDS * dim + (dim if frame else 0) + 2


def _layout_error(dim: int, width: int, what: str, frame: bool = False) -> ValueError:
    p = rod_width(dim, frame)
    if frame:
        formula, fields = "6*dim+2", ("desired acceleration, frame b_j, upstream, action_scale; "
                                      "the env's observe_tree layout with tangential actions")
    else:
        formula, fields = "5*dim+2", ("desired acceleration, upstream, action_scale; the env's "
                                      "observe_tree layout" + (" with projected actions"
                                                               if dim == 3 else ""))
    return ValueError(
        f"RodPolicy expects a rod-major observation of n_rods * {p} numbers per row ({p} = "
        f"{formula} with dim={dim}: direction, rate, desired direction, desired rate, {fields}),"
        f" {what}, got width {width}")


def _n_rods(width: int, dim: int, frame: bool = False) -> int:
    """n-1 from an observation width (a ValueError naming the layout when it does not divide)."""
    p = rod_width(dim, frame)
    if width <= 0 or width % p:
        raise _layout_error(dim, width, "not a multiple of the row", frame)
    return width // p


def _resolve_layout(dim: int, frame: bool | None, obs_width: int, action_width: int
                    ) -> tuple[bool, int, int]:
    """(frame, n_rods, k) of a flat observation / action pair; ValueError when they do not fit.

    ``frame=None`` infers it: in space the observation carries the rod's frame exactly when the
    actions are tangential (2 per rod, on b_j and r̂_j × b_j); never in the plane."""
    if dim not in (2, 3):
        raise ValueError(f"dim must be 2 or 3, got {dim}")
    if frame is None:
        p = rod_width(3, True)
        inferred = dim == 3 and obs_width > 0 and obs_width % p == 0 and (
            action_width == 2 * (obs_width // p))
        try:
            return _resolve_layout(dim, inferred, obs_width, action_width)
        except ValueError as e:
            if dim == 2:
                raise
            raise ValueError(
                f"{e}. In space RodPolicy reads either n_rods * {p} numbers ({p} = 6*dim+2, "
                "the frame b_j after the five fields: tangential actions, 2 per rod) or n_rods * "
                f"{rod_width(3)} ({rod_width(3)} = 5*dim+2: projected actions, 3 per rod); got "
                f"observation {obs_width} and action {action_width} wide") from None
    frame = bool(frame)
    if frame and dim != 3:
        raise ValueError("frame=True needs dim=3: the rod's frame vector b_j is observed only in "
                         "space with tangential actions")
    n = _n_rods(obs_width, dim, frame)
    k, rem = divmod(action_width, n)
    allowed = (1, 2) if dim == 2 else ((2,) if frame else (3,))
    if rem or k not in allowed:
        what = {2: "k = 1 (tangential) or 2 (projected)",
                3: ("k = 2 (tangential, on b_j and r̂_j × b_j: the frame layout)" if frame else
                    "k = 3 (projected; tangential actions in space need the frame layout, "
                    "frame=True)")}[dim]
        raise ValueError(f"the action space must be n_rods * k wide with {what} ({n} rods, "
                         f"dim={dim}, frame={frame}), got {action_width}")
    return frame, n, k


class _Graph(NamedTuple):
    """A batch of B observations as one forest of N = B·n nodes (node b·n + j is rod j of row b).

    ``parent`` holds N (a sink row of zeros) for rods at the leader, so that gathers and scatters
    need no masks."""

    x: th.Tensor  # (N, F) input features
    scale: th.Tensor  # (N, 1) action_scale / SCALE_REF
    parent: th.Tensor  # (N,) long
    inv_children: th.Tensor  # (N, 1) 1 / max(1, children)
    batch: int
    n: int


class _Features(nn.Module):
    """Features and tree indices of a (B, n·P) observation batch (see the module docstring).

    The linear part (scales, tracking errors) is one matmul and the rod-frame part one batched
    matmul: at small n the cost is the number of torch calls, not the arithmetic."""

    def __init__(self, dim: int, frame: bool = False) -> None:
        super().__init__()
        self.dim, self.has_frame = dim, bool(frame) and dim == 3
        d, eye = dim, th.eye(dim)
        # the raw fields -> [dir, rate, ddir, drate, dacc, dir - ddir, rate - drate], scaled
        lin = th.zeros(N_FIELDS * d, 7 * d)
        for i, s in enumerate((1.0, RATE_SCALE, 1.0, RATE_SCALE, ACC_SCALE)):
            lin[i * d:(i + 1) * d, i * d:(i + 1) * d] = eye / s
        lin[0:d, 5 * d:6 * d], lin[2 * d:3 * d, 5 * d:6 * d] = eye, -eye
        lin[d:2 * d, 6 * d:], lin[3 * d:4 * d, 6 * d:] = eye / RATE_SCALE, -eye / RATE_SCALE
        self.register_buffer("lin", lin, persistent=False)
        # direction (dx, dy) -> the rod's frame [[dx, dy], [-dy, dx]] (rows: r̂_j and n̂_j)
        frame = th.tensor([[1.0, 0.0, 0.0, 1.0], [0.0, 1.0, -1.0, 0.0]])
        self.register_buffer("frame", frame, persistent=False)

    @property
    def width(self) -> int:
        """Numbers per rod in the observation it reads."""
        return rod_width(self.dim, self.has_frame)

    @property
    def n_out(self) -> int:
        """Width of the features ``x``."""
        if self.dim == 2:  # 7 world vectors, 6 of them again in (r̂, n̂); upstream r̂ in (r̂, n̂)
            return 2 * (7 * 2 + 12) + 3 + 2
        if self.has_frame:  # 7 vectors in (r̂, b, r̂ × b); the upstream r̂ and b in that frame
            return 2 * 21 + 3 + 6
        return 2 * (21 + 6 + 18) + 3 + 4  # world vectors, v·r̂, P_j v; r̂·r̂_up, r̂ × r̂_up

    def forward(self, obs: th.Tensor) -> _Graph:
        d = self.dim
        obs = obs.float()
        obs = obs.reshape(1, -1) if obs.dim() == 1 else obs.flatten(1)
        batch, width = obs.shape
        n = _n_rods(width, d, self.has_frame)
        N = batch * n
        P = self.width
        rows = obs.reshape(N, P)
        up_f = rows[:, P - 2]
        up = up_f.round().long().view(batch, n)  # NaN / inf fall outside 0..n
        own = th.arange(1, n + 1, device=obs.device)
        if bool(((up.clamp(0, n) != up) | (up == own)).any()):
            raise ValueError(f"RodPolicy: the upstream field must hold rod numbers 0..{n} (0: "
                             "the leader), never the rod's own number; got "
                             f"{up_f.view(batch, n)[(up.clamp(0, n) != up) | (up == own)][:5]}")
        lin = rows[:, :N_FIELDS * d] @ self.lin  # (N, 7d)
        if d == 2:  # every vector but the direction, along r̂_j and along n̂_j
            frame = (rows[:, :2] @ self.frame).view(N, 2, 2)
            f = th.cat([lin, th.matmul(lin.view(N, 7, 2)[:, 1:], frame.transpose(1, 2)).flatten(1)],
                       dim=1)
        elif self.has_frame:  # every vector in the rod's frame (rows r̂_j, b_j, r̂_j × b_j)
            r, b = rows[:, :3], rows[:, N_FIELDS * 3:N_FIELDS * 3 + 3]
            frame = th.stack([r, b, th.linalg.cross(r, b)], dim=1)  # (N, 3, 3)
            f = th.matmul(lin.view(N, 7, 3), frame.transpose(1, 2)).flatten(1)
        else:  # world frame (no smooth frame of r̂ alone): radial parts v·r̂, tangent parts P_j v
            v = lin.view(N, 7, 3)
            r, rest = v[:, :1], v[:, 1:]
            radial = (rest * r).sum(dim=2, keepdim=True)  # (N, 6, 1)
            f = th.cat([lin, radial.flatten(1), (rest - radial * r).flatten(1)], dim=1)

        parent = (th.arange(batch, device=obs.device)[:, None] * n + up - 1).view(N)
        parent = parent.masked_fill(up.view(N) == 0, N)  # the sink row
        f_parent = th.cat([f, f.new_zeros(1, f.shape[1])])[parent]
        children = f.new_zeros(N + 1).index_add_(0, parent, f.new_ones(N))[:N, None]
        scale = rows[:, P - 1:] / SCALE_REF
        parts = [f, f_parent, scale, (parent < N).unsqueeze(1).float(), th.log1p(children)]
        # the upstream rod's direction as this rod sees it (0 at the leader)
        if d == 2:
            parts.append(th.bmm(frame, f_parent[:, :2, None]).view(N, 2))
        elif self.has_frame:  # its r̂ and b in this rod's frame: the frames' relative rotation
            rb = th.cat([r, b], dim=1)
            rb_parent = th.cat([rb, rb.new_zeros(1, 6)])[parent].view(N, 2, 3)
            parts.append(th.bmm(frame, rb_parent.transpose(1, 2)).flatten(1))
        else:
            r, r_up = r[:, 0], f_parent[:, :3]
            parts += [(r * r_up).sum(dim=1, keepdim=True), th.linalg.cross(r, r_up, dim=1)]
        x = th.cat(parts, dim=1)
        return _Graph(x, scale, parent, 1.0 / children.clamp(min=1.0), batch, n)


def _mlp(sizes: list[int], activation: type[nn.Module], last_activation: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(a, b))
        if last_activation or i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


class _Trunk(nn.Module):
    """Encoder and ``rounds`` residual message-passing rounds, from the upstream rod and from the
    mean of the downstream rods (both directions, so information crosses the tree both ways)."""

    def __init__(self, n_in: int, hidden: int, rounds: int, activation: type[nn.Module]) -> None:
        super().__init__()
        self.encoder = _mlp([n_in, hidden, hidden], activation, last_activation=True)
        self.rounds = nn.ModuleList(_mlp([3 * hidden, hidden, hidden], activation, False)
                                    for _ in range(rounds))

    def forward(self, g: _Graph) -> th.Tensor:
        h = self.encoder(g.x)
        for update in self.rounds:
            padded = th.cat([h, h.new_zeros(1, h.shape[1])])
            h_parent = padded[g.parent]
            h_children = padded.new_zeros(padded.shape).index_add_(0, g.parent, h)[:-1]
            h = h + update(th.cat([h, h_parent, h_children * g.inv_children], dim=1))
        return h


class RodPolicy(ActorCriticPolicy):
    """SB3 actor-critic policy with one network shared by every rod (see the module docstring).

    ``PPO(RodPolicy, env, policy_kwargs=dict(dim=2, message_rounds=2))``; train without
    VecNormalize's ``norm_obs``. The spaces fix n only for SB3's own reshapes: the forward passes
    read n from the batch, and :func:`load_rod_model` puts a saved model on an env of another size.

    Args:
        observation_space, action_space, lr_schedule: as for :class:`ActorCriticPolicy`; the
            spaces are flat Boxes, ``n_rods * P`` (:func:`rod_width`: 5*dim+2, or 6*dim+2 with
            the frame) and ``n_rods * k`` wide: k = 1 (tangential in the plane), 2 (tangential
            in space, on b_j and r̂_j × b_j) or ``dim`` (projected).
        dim: 2 (the plane) or 3 (space).
        frame: whether each rod's row carries its frame vector b_j (the env's ``frame`` field,
            there in space with tangential actions); the features then live in the rod's frame.
            None infers it from ``dim`` and the spaces (space with 2 actions per rod: True).
        hidden: width of every hidden layer and of h_j.
        message_rounds: message-passing rounds r: a rod's action depends on the rods within r
            hops of it along the tree and on their upstream rods (r = 0: itself and its upstream
            rod), so r sets how far the decentralized law looks.
        share_trunk: one trunk for actor and critic (cheaper) instead of one each (SB3's default
            of separate networks, so the value loss does not pull on the actor's features).
        log_std_init: initial log-std of each of the k action components (shared by all rods).
        activation_fn, ortho_init, **kwargs: as for :class:`ActorCriticPolicy` (``net_arch`` and
            ``use_sde`` are not supported).

    The resolved ``frame`` is among the constructor parameters (``policy.save``), and
    :func:`load_rod_model` passes it explicitly when it loads a PPO zip.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Callable[[float], float],
        dim: int = 2,
        frame: bool | None = None,
        hidden: int = 64,
        message_rounds: int = 2,
        share_trunk: bool = False,
        log_std_init: float = -1.5,
        activation_fn: type[nn.Module] = nn.Tanh,
        ortho_init: bool = True,
        net_arch: Any = None,
        use_sde: bool = False,
        **kwargs: Any,
    ) -> None:
        if net_arch:
            raise ValueError("RodPolicy has no net_arch: use hidden and message_rounds")
        if use_sde:
            raise ValueError("RodPolicy does not support gSDE (use_sde=True)")
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim}")
        if message_rounds < 0 or hidden < 1:
            raise ValueError("message_rounds must be >= 0 and hidden >= 1")
        if not (isinstance(observation_space, spaces.Box) and isinstance(action_space, spaces.Box)
                and len(observation_space.shape) == 1 and len(action_space.shape) == 1):
            raise ValueError("RodPolicy needs flat Box observation and action spaces")
        self.frame, _, k = _resolve_layout(dim, frame, observation_space.shape[0],
                                           action_space.shape[0])
        self.dim, self.hidden, self.message_rounds = dim, hidden, message_rounds
        self.share_trunk, self.per_rod_actions = share_trunk, k
        super().__init__(observation_space, action_space, lr_schedule, net_arch=[],
                         activation_fn=activation_fn, ortho_init=ortho_init, use_sde=False,
                         log_std_init=log_std_init, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.pop("net_arch", None)
        data.update(dim=self.dim, frame=self.frame, hidden=self.hidden,
                    message_rounds=self.message_rounds, share_trunk=self.share_trunk)
        return data

    def _build(self, lr_schedule: Callable[[float], float]) -> None:
        """The trunks, heads, log-std and optimizer (SB3's init gains: √2, 0.01 actor out, 1 value
        out)."""
        self.features = _Features(self.dim, self.frame)
        n_in, H, k = self.features.n_out, self.hidden, self.per_rod_actions
        act = self.activation_fn
        self.pi_trunk = _Trunk(n_in, H, self.message_rounds, act)
        self.vf_trunk = None if self.share_trunk else _Trunk(n_in, H, self.message_rounds, act)
        self.action_head = _mlp([H, H, k], act, last_activation=False)
        self.action_skip = nn.Linear(n_in, k, bias=False)
        self.value_head = _mlp([2 * H, H, 1], act, last_activation=False)
        self.log_std = nn.Parameter(th.full((k,), float(self.log_std_init)))
        if self.ortho_init:
            hidden_modules = [self.pi_trunk, self.vf_trunk, self.action_head, self.value_head]
            for module in hidden_modules:
                if module is not None:
                    module.apply(lambda m: self.init_weights(m, gain=np.sqrt(2)))
            for out, gain in ((self.action_head[-1], 0.01), (self.action_skip, 0.01),
                              (self.value_head[-1], 1.0)):
                self.init_weights(out, gain=gain)
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1),
                                              **self.optimizer_kwargs)

    # -- the pieces --------------------------------------------------------------------------
    def _graph(self, obs: th.Tensor) -> _Graph:
        return self.features(obs)

    def _latents(self, g: _Graph, actor: bool = True, critic: bool = True
                 ) -> tuple[th.Tensor | None, th.Tensor | None]:
        h_pi = self.pi_trunk(g) if actor or self.vf_trunk is None else None
        h_vf = (h_pi if self.vf_trunk is None else self.vf_trunk(g)) if critic else None
        return h_pi, h_vf

    def _mean(self, h: th.Tensor, g: _Graph) -> th.Tensor:
        """The mean action (B, n·k), rod-major: (action_scale / SCALE_REF) · (head + skip)."""
        return (g.scale * (self.action_head(h) + self.action_skip(g.x))).view(g.batch, -1)

    def _distribution(self, h: th.Tensor, g: _Graph) -> Distribution:
        """Diagonal Gaussian over the flat action; every rod has the same k log-stds."""
        assert isinstance(self.action_dist, DiagGaussianDistribution)
        log_std = self.log_std.expand(g.n, self.per_rod_actions).reshape(-1)
        return self.action_dist.proba_distribution(self._mean(h, g), log_std)

    def _value(self, h: th.Tensor, g: _Graph) -> th.Tensor:
        h = h.view(g.batch, g.n, -1)
        return self.value_head(th.cat([h.mean(dim=1), h.amax(dim=1)], dim=1))

    # -- SB3's interface ---------------------------------------------------------------------
    def forward(self, obs: th.Tensor, deterministic: bool = False
                ) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """Actions, values and log-probabilities (PPO's rollout step)."""
        g = self._graph(obs)
        h_pi, h_vf = self._latents(g)
        dist = self._distribution(h_pi, g)
        actions = dist.get_actions(deterministic=deterministic)
        return actions, self._value(h_vf, g), dist.log_prob(actions)

    def evaluate_actions(self, obs: th.Tensor, actions: th.Tensor
                         ) -> tuple[th.Tensor, th.Tensor, th.Tensor | None]:
        """Values, log-likelihood and entropy of ``actions`` (PPO's update)."""
        g = self._graph(obs)
        if actions.shape[-1] != g.n * self.per_rod_actions:
            raise ValueError(f"actions must be n_rods * k = {g.n} * {self.per_rod_actions} wide "
                             f"for this observation, got {tuple(actions.shape)}")
        h_pi, h_vf = self._latents(g)
        dist = self._distribution(h_pi, g)
        return self._value(h_vf, g), dist.log_prob(actions), dist.entropy()

    def get_distribution(self, obs: th.Tensor) -> Distribution:
        """The action distribution (runs the actor trunk only)."""
        g = self._graph(obs)
        return self._distribution(self._latents(g, critic=False)[0], g)

    def predict_values(self, obs: th.Tensor) -> th.Tensor:
        """Values (B, 1) (runs the critic trunk only, unless shared)."""
        g = self._graph(obs)
        return self._value(self._latents(g, actor=False)[1], g)

    def _predict(self, observation: th.Tensor, deterministic: bool = False) -> th.Tensor:
        if deterministic:  # the mean, without building the Gaussian (its checks cost ~10% at n=10)
            g = self._graph(observation)
            return self._mean(self._latents(g, critic=False)[0], g)
        return self.get_distribution(observation).get_actions(deterministic=False)


def _env_dim(env: Any) -> int | None:
    """The space dimension of a sar_gym env (single or vector, wrapped or not), None for others."""
    for obj in (env, getattr(env, "unwrapped", None)):
        try:
            spec = getattr(obj, "sar_spec", None)
        except AttributeError:  # a VecEnv wrapper that finds no such attribute below it
            spec = None
        if spec is not None:
            return int(spec.dim)
    return None


def _describe(dim: int, frame: bool, k: int) -> str:
    mode = "projected" if k == dim else "tangential"
    return f"{dim}D {mode} ({k} action(s) per rod{', rod frame b_j observed' if frame else ''})"


def load_rod_model(path: str | Path, env: gym.Env | VecEnv, device: str = "cpu") -> PPO:
    """A saved PPO-with-:class:`RodPolicy` zip, set up to act on ``env`` whatever its size.

    The zip's parameters do not depend on n, so SB3 loads them as they are; only the spaces it
    saved (which it would check the env against) are replaced by ``env``'s. ``env`` must give raw
    observations (no VecNormalize). ValueError when the zip's policy is not a RodPolicy, or when
    ``env`` is not of the model's kind: its dimension (a planar model on a space env) or its
    layout (tangential with the rod frame vs projected), read from the saved policy kwargs
    (``dim``, ``frame``; an older zip without ``frame`` is resolved from its saved spaces).
    """
    if isinstance(env, VecNormalize) and env.norm_obs:
        raise ValueError("RodPolicy reads raw observations: VecNormalize's per-dimension obs "
                         "statistics depend on n (use norm_obs=False)")
    custom = {"observation_space": env.observation_space, "action_space": env.action_space}
    data, _, _ = load_from_zip_file(path, device=device, load_data=True)
    data = data or {}
    policy_class = data.get("policy_class")
    if not (isinstance(policy_class, type) and issubclass(policy_class, RodPolicy)):
        raise ValueError(f"{path}: its policy is {policy_class!r}, not a RodPolicy")
    kwargs = dict(data.get("policy_kwargs") or {})
    dim = int(kwargs.get("dim", 2))
    trained_obs, trained_act = data["observation_space"], data["action_space"]
    frame, _, k = _resolve_layout(dim, kwargs.get("frame"), trained_obs.shape[0],
                                  trained_act.shape[0])
    trained = _describe(dim, frame, k)
    env_dim = _env_dim(env)
    if env_dim is not None and env_dim != dim:
        raise ValueError(f"{path} is a {trained} model (RodPolicy dim={dim}): it cannot act on "
                         f"a {env_dim}D env; train a RodPolicy on a {env_dim}D env instead")
    obs_w, act_w = env.observation_space.shape[0], env.action_space.shape[0]
    try:
        env_frame, _, env_k = _resolve_layout(dim, None, obs_w, act_w)
    except ValueError as e:
        raise ValueError(f"{path} is a {trained} model; this env's spaces (observation {obs_w}, "
                         f"action {act_w} wide) do not fit it: {e}") from None
    if (env_frame, env_k) != (frame, k):
        raise ValueError(f"{path} is a {trained} model; this env is "
                         f"{_describe(dim, env_frame, env_k)}: make the env with the model's "
                         "action_mode")
    custom["policy_kwargs"] = {**kwargs, "dim": dim, "frame": frame}
    return PPO.load(path, env=env, device=device, custom_objects=custom)
