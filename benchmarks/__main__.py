"""``python -m benchmarks [--quick]``: every benchmark, one summary table (see run.py)."""

import sys

from benchmarks.run import main

sys.exit(main())
