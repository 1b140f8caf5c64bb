"""What the long waits print while they run: a phase line, then a progress bar (tqdm), on stderr.

stdout keeps the reports (tables, results, paths); everything here goes to **stderr**, so a
``python train.py > log`` still shows it on the terminal and ``&> log`` (CI) records it.

- :func:`phase` prints one line saying what starts and how big it is
  (``tuning gains: 48 (k_c, k_v) pairs x 16 episodes on sar_gym/TwoLink-v0``).
- :func:`bar` is a :class:`Bar` (a tqdm bar) counting its units. On a terminal it redraws in
  place, at most every :data:`TTY_INTERVAL_S` s. Elsewhere (a file, a pipe, CI) each redraw is
  a whole line: the first :data:`LOG_INTERVAL_S` s after the last line this module wrote (a
  phase line, another bar's), then at most one per :data:`LOG_INTERVAL_S` s, and a last one
  when the phase ends. A phase shorter than that leaves its phase line only, and a log gets
  about one line per 10 s rather than hundreds.
  A thread redraws a bar whose count has not moved for that long (one GIF, one trial's
  training), elapsed time on, so that no wait is silent for much more than 10 s.

Who prints: a library function's ``progress`` argument True shows its progress, False hides
it, and None (the default) follows the innermost :func:`shown`; outside any, the process's
default: shown when the process runs one of this project's CLIs (``train.py``,
``python -m agents.<cli>``), hidden otherwise (tests, notebooks, library use, Ray workers).
``--quiet`` (:func:`add_quiet_flag`: train.py and every ``agents`` CLI) enters
``shown(False)`` through :func:`unless_quiet`.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from contextvars import ContextVar
from pathlib import Path
from typing import Any, TextIO

from tqdm import tqdm

LOG_INTERVAL_S = 10.0  # off a terminal: a line at most this often, the first after this long
TTY_INTERVAL_S = 0.5  # on a terminal: a redraw at most this often

_LAST_LINE = [time.time()]  # when this module last wrote a line (a phase's, a bar's)
_SHOWN: ContextVar[bool | None] = ContextVar("agents_progress_shown", default=None)
_TRAIN = Path(__file__).resolve().parents[1] / "train.py"


@contextmanager
def shown(on: bool = True) -> Iterator[None]:
    """Progress shown (``on``) or hidden inside, for every call whose ``progress`` is None."""
    token = _SHOWN.set(bool(on))
    try:
        yield
    finally:
        _SHOWN.reset(token)


def add_quiet_flag(parser: argparse.ArgumentParser) -> None:
    """The CLIs' ``--quiet``: no progress on stderr, the same stdout."""
    parser.add_argument("--quiet", action="store_true",
                        help="no progress lines on stderr (what runs, how far along); stdout's "
                             "results are the same")


def unless_quiet(args: argparse.Namespace) -> AbstractContextManager[None]:
    """``shown(False)`` for a run given ``--quiet``, else nothing."""
    return shown(False) if getattr(args, "quiet", False) else nullcontext()


def silence() -> None:
    """Progress hidden from now on in this thread's context (a worker process whose parent
    shows the progress of the whole)."""
    _SHOWN.set(False)


def cli_process() -> bool:
    """Whether this process runs one of the project's CLIs: ``__main__`` is train.py or a
    module of :mod:`agents` (``python -m agents.evaluate``, a study's spawned workers)."""
    main = sys.modules.get("__main__")
    name = getattr(getattr(main, "__spec__", None), "name", None) or ""
    if name.startswith("agents."):
        return True
    file = getattr(main, "__file__", None)
    return file is not None and Path(file).resolve() == _TRAIN


def enabled(progress: bool | None = None) -> bool:
    """``progress`` itself when given, else the innermost :func:`shown`'s, else
    :func:`cli_process`."""
    if progress is not None:
        return bool(progress)
    inside = _SHOWN.get()
    return cli_process() if inside is None else inside


def _isatty(fp: TextIO) -> bool:
    try:
        return fp.isatty()
    except (AttributeError, ValueError):
        return False


def phase(text: str, progress: bool | None = None) -> None:
    """One line on stderr saying what starts (when progress is shown)."""
    if enabled(progress):
        print(text, file=sys.stderr, flush=True)
        _LAST_LINE[0] = time.time()


class _Lines:
    """A file for tqdm off a terminal: each redraw becomes one whole line (no ``\\r``)."""

    def __init__(self, fp: TextIO) -> None:
        self.fp = fp

    def write(self, s: str) -> None:
        s = s.replace("\r", "").strip()
        if s:
            self.fp.write(s + "\n")
            _LAST_LINE[0] = time.time()

    def flush(self) -> None:
        self.fp.flush()


class Bar(tqdm):
    """A tqdm bar with a heartbeat: a daemon thread redraws it (count unchanged, elapsed time
    on) when its last redraw is older than its interval, until it closes."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._closing = threading.Event()
        super().__init__(*args, **kwargs)
        if not self.disable:
            threading.Thread(target=self._heartbeat, name="progress-heartbeat",
                             daemon=True).start()

    def _heartbeat(self) -> None:
        while not self._closing.wait(min(0.25, max(0.1, self.mininterval))):
            self.beat()

    def beat(self) -> None:
        """Redraw if the last redraw is older than the bar's interval (and its delay is past)."""
        with self.get_lock():
            if self.disable or self._closing.is_set():
                return
            now = self._time()
            if now - self.last_print_t >= self.mininterval and now >= self.start_t + self.delay:
                self.refresh(nolock=True)
                self.last_print_t = now

    def close(self) -> None:
        with self.get_lock():
            self._closing.set()
        super().close()


def bar(total: int | None, desc: str, unit: str = "it", progress: bool | None = None,
        **kwargs: Any) -> Bar:
    """A :class:`Bar` on stderr (disabled, and silent, when progress is not shown)."""
    on = enabled(progress)
    fp = sys.stderr  # looked up now: pytest's capture replaces it
    tty = on and _isatty(fp)
    since = time.time() - _LAST_LINE[0]
    settings: dict[str, Any] = {
        "total": total, "desc": desc, "unit": unit, "disable": not on, "leave": True,
        "miniters": 1, "file": fp if tty else _Lines(fp), "dynamic_ncols": tty,
        "mininterval": TTY_INTERVAL_S if tty else LOG_INTERVAL_S,
        "delay": 0.0 if tty else max(0.0, LOG_INTERVAL_S - since), "ascii": None if tty else True,
        "ncols": None if tty else 100}
    return Bar(**{**settings, **kwargs})


def seconds(t0: float) -> str:
    """Time since ``t0`` (a ``time.perf_counter()``), as ``12.3 s``."""
    return f"{time.perf_counter() - t0:.1f} s"
