"""Every seed range of the training side, in one place, so that none overlaps another.

| seeds | used by | for |
|---|---|---|
| ``seed + i``, i < n_envs (``train.py --seed``) | training | PPO's rollouts |
| ``TUNING_SEED + i`` | :mod:`agents.evaluation.tuning` | the gain search behind |
| | | ``baseline_tuned`` |
| ``VALIDATION_SEED + i`` | :mod:`agents.training.callbacks` | the evaluations during training |
| ``EVAL_SEED + i`` | :mod:`agents.evaluation.comparison` | the final, held-out comparison |

Sub-env i of a batch seeded s is seeded s + i, so each range holds at most 400 000 episodes.
"""

from __future__ import annotations

TRAINING_SEED = 0
TUNING_SEED = 500_000
VALIDATION_SEED = 900_000
EVAL_SEED = 1_000_000


def check_training_seed(seed: int, n_envs: int) -> None:
    """ValueError if the training envs' seeds (seed .. seed + n_envs - 1) reach the held-out
    ranges."""
    if seed < 0 or seed + n_envs > TUNING_SEED:
        raise ValueError(f"training seed {seed} with {n_envs} envs would use seeds "
                         f"{seed}..{seed + n_envs - 1}; training seeds must lie in "
                         f"0..{TUNING_SEED - 1} (tuning, validation and evaluation use "
                         f"{TUNING_SEED}, {VALIDATION_SEED} and {EVAL_SEED} onwards)")
