"""sar_gym's speed benchmarks: ``python -m benchmarks [--quick] [--repeat K] [--out FILE.json]``.

:mod:`benchmarks.harness` holds the result record, the timing helpers and the JSON / table output;
one module per comparison (:mod:`~benchmarks.simulate`, :mod:`~benchmarks.env_step`,
:mod:`~benchmarks.vector`, :mod:`~benchmarks.scale`, and apart :mod:`~benchmarks.ppo_share`) exposes
``run(quick) -> list[Row]``; :mod:`benchmarks.authors_method` is the independent peer for
``simulate``. Speed is measured here, never in unit tests.
"""

import os

# The dense numpy peers run single-threaded: on a busy 2-core machine OpenBLAS's spin-waiting
# threads make a 100 x 100 solve ~500x slower. This must precede numpy's import.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
