"""Ray (the ``distributed`` extra): the study's trials as Ray Tune trials, RLlib training.

| module | role |
|---|---|
| :mod:`agents.distributed.tune_backend` | the study's trials as Ray Tune trials |
| | (``--backend ray``) |
| :mod:`agents.distributed.rllib` | RLlib PPO on the native vector env, or one policy per rod |
"""
