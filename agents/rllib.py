"""``python -m agents.rllib``: RLlib PPO on the native vector env, or one policy per rod.

Its code is :mod:`agents.distributed.rllib`. This module keeps the documented command, and
``import agents.rllib`` gives that module itself (the same object in ``sys.modules``).
"""

import sys

from agents.distributed import rllib as _impl

# The documented command's module; its code is agents.distributed.rllib.
if __name__ == "__main__":
    _impl.main()
else:
    sys.modules[__name__] = _impl
