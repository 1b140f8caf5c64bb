"""One error path for every command line (train.py, ``agents.evaluate``, ``agents.study``,
``agents.transfer``, ``agents.rllib``): an expected failure, a bad input or a bad file, ends the
run as argparse's own errors do, with ``prog: error: message`` on stderr and exit status 2,
never a traceback. Only the classes a caller names (default :data:`EXPECTED`) are caught; any
other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import NoReturn

import gymnasium as gym
import yaml

# what a user's input or files raise: bad values and JSON (ValueError, with ModelEnvMismatch and
# agents.training.resume.CheckpointError), missing or unreadable files (OSError), gymnasium's own
# errors
# (an unknown id: NameNotFound) and a malformed hyperparameter file
EXPECTED: tuple[type[BaseException], ...] = (ValueError, OSError, gym.error.Error,
                                             yaml.YAMLError)
# building an env from --env and --env-kwargs, or reading its config, raises these as well: an
# unknown kwarg (TypeError) and a config entry that is no literal (SyntaxError)
ENV_ERRORS: tuple[type[BaseException], ...] = (*EXPECTED, TypeError, SyntaxError)


class UsageError(SystemExit):
    """Exit status 2 whose ``str()`` is the message (printed already, as argparse does)."""

    def __init__(self, message: str) -> None:
        super().__init__(2)
        self.message = message

    def __str__(self) -> str:
        return self.message


def fail(prog: str | argparse.ArgumentParser, message: str) -> NoReturn:
    """Print ``prog: error: message`` (one line) to stderr and exit with status 2."""
    if isinstance(prog, argparse.ArgumentParser):
        prog = prog.prog
    print(f"{prog}: error: {message}", file=sys.stderr)
    raise UsageError(message)


@contextmanager
def user_errors(prog: str | argparse.ArgumentParser, prefix: str = "",
                kinds: tuple[type[BaseException], ...] = EXPECTED) -> Iterator[None]:
    """Turn an exception of ``kinds`` raised in the block into :func:`fail` (``prefix`` +
    its message)."""
    try:
        yield
    except kinds as e:
        fail(prog, f"{prefix}{e}")
