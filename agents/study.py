"""``python -m agents.study``: a multi-seed study of the learned variants under every condition.

Its code is :mod:`agents.studies.study`. This module keeps the documented command, and
``import agents.study`` gives that module itself (the same object in ``sys.modules``).
"""

import sys

from agents.studies import study as _impl

# The documented command's module; its code is agents.studies.study.
if __name__ == "__main__":
    _impl.main()
else:
    sys.modules[__name__] = _impl
