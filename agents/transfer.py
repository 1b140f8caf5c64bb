"""``python -m agents.transfer``: the per-rod policy, trained on small trees, zero-shot on large.

Its code is :mod:`agents.studies.transfer`. This module keeps the documented command, and
``import agents.transfer`` gives that module itself (the same object in ``sys.modules``).
"""

import sys

from agents.studies import transfer as _impl

# The documented command's module; its code is agents.studies.transfer.
if __name__ == "__main__":
    _impl.main()
else:
    sys.modules[__name__] = _impl
