"""The per-episode and per-step draws of :mod:`sar_gym.conditions`, for the B systems of a batch.

:class:`Disturbances` is what a :class:`~sar_gym.envs.batch.SARBatch` calls around its compiled
step when a condition draws anything: the true masses at each reset, the action delay line, the
pushes before a step and the observation noise after it. Each system has its own generator,
spawned from its env's at reset (:meth:`Disturbances.start`), so sub-env i of a vector env draws
what the single env seeded s + i draws.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from sar_gym.conditions import Conditions
from sar_gym.envs.spec import DIRECTION, RATE, SARSpec

Array = NDArray[np.float64]


class Disturbances:
    """The drawn conditions of B systems: masses, delayed actions, pushes, observation noise.

    Args:
        conditions: the env's validated conditions.
        spec: its env spec (the observation's layout and bounds).
        num: B.
        action_shape: (n-1, k), the step's action buffer per system.
    """

    def __init__(self, conditions: Conditions, spec: SARSpec, num: int,
                 action_shape: tuple[int, ...]) -> None:
        self.conditions = conditions
        # replaced at every start; unseeded until then (draws after a set_state before any
        # reset are as random as an unseeded env's np_random)
        self.rngs = [np.random.default_rng() for _ in range(num)]
        self.queue = np.zeros((conditions.action_delay, num, *action_shape))
        self.head = 0
        layout = spec.obs
        per_rod, d = layout.per_rod, layout.dim
        measured = [per_rod * j + f * d + a for j in range(layout.n_edges)
                    for f in (DIRECTION, RATE) for a in range(d)]
        self.noisy = np.array(measured, dtype=np.intp)  # r_ej/ℓ_j and ṙ_ej/ℓ_j entries
        space = spec.observation_space()
        self.low, self.high = space.low[self.noisy], space.high[self.noisy]

    def start(self, b: int, rng: np.random.Generator, nominal_masses: Array) -> Array:
        """A new episode of system b: spawn its generator from ``rng`` (the env's), clear its
        delay line, and return its true masses m̄_i · U(lo, hi) from its ``nominal_masses``
        m̄_i (n,) (those themselves without ``mass_range``)."""
        self.rngs[b] = np.random.default_rng(rng.integers(0, 2**63))
        self.queue[:, b] = 0.0
        m = np.asarray(nominal_masses, dtype=np.float64)
        if self.conditions.mass_range is None:
            return m
        lo, hi = self.conditions.mass_range
        return m * self.rngs[b].uniform(lo, hi, m.size)

    def delay(self, actions: Array) -> None:
        """Swap the chosen actions (B, n-1, k) for those chosen ``action_delay`` steps ago."""
        if self.queue.shape[0] == 0:
            return
        slot = self.queue[self.head]
        chosen = actions.copy()
        np.copyto(actions, slot)
        np.copyto(slot, chosen)
        self.head = (self.head + 1) % self.queue.shape[0]

    def pushes(self, push: Array, live: Any) -> None:
        """Draw this step's pushes into ``push`` (B, n, d), for the systems in ``live``."""
        c = self.conditions
        push[:] = 0.0
        if not (c.push_force > 0 and c.push_prob > 0):
            return
        n, d = push.shape[1:]
        for b in np.flatnonzero(live):
            rng = self.rngs[b]
            if rng.random() < c.push_prob:
                i = rng.integers(1, n)  # a follower
                direction = rng.normal(size=d)
                push[b, i] = c.push_force * direction / np.linalg.norm(direction)

    def noise(self, obs: NDArray[np.float32], rows: Any) -> None:
        """Add N(0, σ²) to the measured entries of ``obs`` (B, size) in ``rows`` (system
        indices), clipped to the observation's bounds."""
        sigma = self.conditions.obs_noise
        if sigma <= 0:
            return
        for b in rows:
            x = obs[b, self.noisy] + self.rngs[b].normal(0.0, sigma, self.noisy.size)
            obs[b, self.noisy] = np.clip(x, self.low, self.high)
