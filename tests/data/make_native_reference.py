"""Record the physics of the numba kernel, as reference data for the compiled one (issue 24).

Run once, at the numba commit named in the npz (``commit``), from a checkout whose ``sar_gym`` is
the numba kernel: ``python tests/data/make_native_reference.py``. It writes
``tests/data/native_reference.npz``, which ``tests/test_native_reference.py`` reads:

- ``<id>/roll_Q``, ``roll_Qdot``, ``roll_t`` (C, n, d): a 500-step rollout under the analytic
  controller (:class:`sar_gym.baselines.DecentralizedController`, eq. (proposed_future_control))
  from the id's default start (``reset(seed=0)``), at the checkpoints ``CHECKPOINTS`` (0 is the
  start, the last the final state), and the rewards of every step;
- ``<id>/tr_Q0``, ``tr_Qdot0``, ``tr_t0``, ``tr_action``, ``tr_Q1``, ``tr_Qdot1``, ``tr_reward``:
  ``N_TRANSITIONS`` single transitions, each from a state of that rollout (placed with
  ``set_state``) under a random action drawn from ``default_rng(1)``.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import gymnasium as gym
import numpy as np

import sar_gym
from sar_gym.baselines import DecentralizedController

# The ids and their kwargs: every registered id, RandomTree also with 50 links (the tree solver).
CASES = {
    "TwoLink": ("sar_gym/TwoLink-v0", {}),
    "FiveLink": ("sar_gym/FiveLink-v0", {}),
    "Chain": ("sar_gym/Chain-v0", {}),
    "RandomTree": ("sar_gym/RandomTree-v0", {}),
    "RandomTree50": ("sar_gym/RandomTree-v0", {"n_links": 50}),
    "Star": ("sar_gym/Star-v0", {}),
    "FiveLink3D": ("sar_gym/FiveLink3D-v0", {}),
    "RandomTree3D": ("sar_gym/RandomTree3D-v0", {}),
    "CartPendulums": ("sar_gym/CartPendulums-v0", {}),
}
STEPS = 500
CHECKPOINTS = (0, 100, 200, 300, 400, 500)
N_TRANSITIONS = 20


def rollout(env_id: str, kwargs: dict) -> dict[str, np.ndarray]:
    """The rollout and the transitions of one case (see the module docstring)."""
    env = gym.make(env_id, **kwargs)
    u = env.unwrapped
    obs, _ = env.reset(seed=0)
    policy = DecentralizedController(env)
    states, rewards = [u.state], []
    for _ in range(STEPS):
        action, _ = policy.predict(obs)
        obs, r, terminated, truncated, _ = env.step(action)
        rewards.append(r)
        states.append(u.state)
        if terminated or truncated:
            break
    if len(states) != STEPS + 1:
        raise RuntimeError(f"{env_id} {kwargs}: the rollout ended after {len(states) - 1} steps")
    out = {
        "roll_Q": np.stack([states[c].Q for c in CHECKPOINTS]),
        "roll_Qdot": np.stack([states[c].Qdot for c in CHECKPOINTS]),
        "roll_t": np.array([states[c].t for c in CHECKPOINTS]),
        "roll_reward": np.array(rewards),
    }
    rng = np.random.default_rng(1)
    picks = np.linspace(0, STEPS - 1, N_TRANSITIONS).astype(int)
    starts = [states[p] for p in picks]
    actions = [rng.uniform(-1.0, 1.0, env.action_space.shape).astype(env.action_space.dtype)
               for _ in picks]
    env.close()
    out.update({"tr_Q0": np.array([s.Q for s in starts]),
                "tr_Qdot0": np.array([s.Qdot for s in starts]),
                "tr_t0": np.array([s.t for s in starts]), "tr_action": np.array(actions)})
    out.update(transitions(env_id, kwargs, out["tr_Q0"], out["tr_Qdot0"], out["tr_t0"],
                           out["tr_action"]))
    return out


def transitions(env_id: str, kwargs: dict, Q0: np.ndarray, Qdot0: np.ndarray, t0: np.ndarray,
                actions: np.ndarray) -> dict[str, np.ndarray]:
    """One step from each state (Q0[i], Qdot0[i], t0[i]) under actions[i], each from a fresh
    ``reset(seed=0)`` (the episode's leader force) and ``set_state``: tr_Q1, tr_Qdot1, tr_reward."""
    env = gym.make(env_id, **kwargs)
    u = env.unwrapped
    rows: dict[str, list] = {"tr_Q1": [], "tr_Qdot1": [], "tr_reward": []}
    for Q, Qdot, t, a in zip(Q0, Qdot0, t0, actions, strict=True):
        env.reset(seed=0)
        u.set_state(Q, Qdot, float(t))
        _, r, _, _, _ = env.step(a)
        rows["tr_Q1"].append(u.state.Q)
        rows["tr_Qdot1"].append(u.state.Qdot)
        rows["tr_reward"].append(r)
    env.close()
    return {k: np.array(v) for k, v in rows.items()}


def main() -> None:
    root = Path(__file__).resolve().parents[2]
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                            text=True, check=True).stdout.strip()
    data = {"commit": np.array(commit), "sar_gym_file": np.array(sar_gym.__file__)}
    for name, (env_id, kwargs) in CASES.items():
        for k, v in rollout(env_id, kwargs).items():
            data[f"{name}/{k}"] = v
        print(name, "done", flush=True)
    np.savez_compressed(Path(__file__).with_name("native_reference.npz"), **data)


if __name__ == "__main__":
    main()
