"""``python -m agents.evaluate``: a saved PPO model against the paper's controller.

Its code is :mod:`agents.evaluation.evaluate`. This module keeps the documented command, and
``import agents.evaluate`` gives that module itself (the same object in ``sys.modules``).
"""

import sys

from agents.evaluation import evaluate as _impl

# The documented command's module; its code is agents.evaluation.evaluate.
if __name__ == "__main__":
    _impl.main()
else:
    sys.modules[__name__] = _impl
