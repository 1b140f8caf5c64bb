"""Where numba keeps sar_gym's compiled code: one folder per version of the package's source.

numba invalidates a cached function only when *its own* file changes, not when a function it
inlines from another module does (step.py inlines kernel.py), so an edited checkout could run
stale machine code. Keying the cache folder by a hash of every source file of the package
rules that out. An explicit ``NUMBA_CACHE_DIR`` is respected as it is.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


def configure() -> None:
    """Point numba's cache at ``$XDG_CACHE_HOME/sar_gym/numba/<source hash>`` (~/.cache by
    default), unless NUMBA_CACHE_DIR is set or that folder cannot be created (then numba's own
    default, __pycache__, is kept). Must run before the jitted modules are imported."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    import numba

    package = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    root = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    folder = root / "sar_gym" / "numba" / digest.hexdigest()[:16]
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    numba.config.CACHE_DIR = str(folder)
