"""The README's examples run, and CI runs exactly the README's test command."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README, flags=re.S)


def _shell_lines(containing: str) -> list[str]:
    return [line for b in _blocks("bash") for line in b.splitlines() if containing in line]


@pytest.mark.parametrize("code", _blocks("python"), ids=lambda c: c.splitlines()[0][:40])
def test_readme_python_examples_run(code: str) -> None:
    """Every ```python block of the README executes without error."""
    exec(compile(code, "README.md", "exec"), {})


def test_ci_runs_the_readme_test_command() -> None:
    """.ci/run's test line is, verbatim, the README's test command (torch==2.13.0 first)."""
    commands = _shell_lines("pytest")
    assert len(commands) == 1, commands
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert commands[0] in ci
    assert commands[0].startswith("pip install torch==2.13.0 && ")


def test_readme_main_job_installs_torch_first() -> None:
    """The main-job command installs the CPU torch wheel before anything that needs torch."""
    main = _shell_lines('-e ".[train]"')
    assert main and main[0].startswith("pip install torch==2.13.0 && ")
