"""The test tiers (issue 21, item 6): ``python -m pytest -m "not slow"`` is the inner loop, and
``ruff check`` is a test.

The fast tier must cover every module: for each module of ``sar_gym`` and ``agents``, some test
that is not marked ``slow`` lives in a test file that imports it directly (``import m``,
``from m import x``) or runs it (``python -m m``, or its path). Read from the tests' source
(:mod:`ast`), so a module whose every test moved to the slow tier is named here.
"""

from __future__ import annotations

import ast
import re
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TESTS = REPO / "tests"
PACKAGES = ("sar_gym", "agents")


def _modules() -> set[str]:
    out = set()
    for package in PACKAGES:
        for path in (REPO / package).rglob("*.py"):
            if "__pycache__" in path.parts:
                continue
            parts = path.relative_to(REPO).with_suffix("").parts
            out.add(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return out


def _is_slow(decorators: list[ast.expr]) -> bool:
    return any("slow" in ast.unparse(d) for d in decorators)


def _fast_tests(tree: ast.Module) -> int:
    """The test functions of a file that are not marked slow (by decorator or pytestmark)."""
    marked = any(isinstance(n, ast.Assign) and any(getattr(t, "id", "") == "pytestmark"
                                                    for t in n.targets)
                 and "slow" in ast.unparse(n.value) for n in tree.body)
    if marked:
        return 0
    count = 0
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.name.startswith(
                "test") and not _is_slow(node.decorator_list):
            count += 1
    return count


def _uses(tree: ast.Module, text: str, modules: set[str]) -> set[str]:
    """The package modules a test file imports directly or runs."""
    used = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            used |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            used.add(node.module)
            used |= {f"{node.module}.{a.name}" for a in node.names}
    used |= set(re.findall(r"-m[\"',\s]+([a-z_][\w.]*)", text))
    used |= {p.replace("/", ".").removesuffix(".py")
             for p in re.findall(r"((?:sar_gym|agents)/[\w/]+\.py)", text)}
    return used & modules


def test_the_fast_tier_covers_every_module():
    modules = _modules()
    covered: set[str] = set()
    for path in TESTS.glob("test_*.py"):
        text = path.read_text()
        tree = ast.parse(text)
        if _fast_tests(tree):
            covered |= _uses(tree, text, modules)
    # a package counts as covered through its modules (its __init__ runs on their import)
    packages = {m for m in modules if (REPO / m.replace(".", "/") / "__init__.py").is_file()}
    covered |= {p for p in packages if any(m.startswith(p + ".") for m in covered)}
    missing = sorted(modules - covered)
    assert not missing, (f"no fast test imports or runs {missing}: give each a test that is not "
                         "marked slow")


def test_the_slow_marker_is_registered():
    """``-m "not slow"`` selects by a registered marker (pyproject's [tool.pytest.ini_options]);
    an unregistered one would only warn, and a typo would select everything."""
    text = (REPO / "pyproject.toml").read_text()
    assert re.search(r'markers\s*=\s*\[[^\]]*"slow:', text), "register the slow marker"


def test_ruff_is_clean():
    """``ruff check .`` (pyproject's [tool.ruff]) finds nothing."""
    ruff = shutil.which("ruff")
    if ruff is None:
        pytest.skip("ruff is not installed (it is in the test extra)")
    done = subprocess.run([ruff, "check", "."], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
