"""The layout of ``agents/`` (issue 21, item 3): grouped by role into subpackages, at most 8
top-level modules, no import cycle, the documented commands at the top, and the names committed
``model.zip`` files pickle still importable.

The import graph is read from the source (:mod:`ast`), deferred imports inside functions
included, so a cycle that only a rare code path would close is still found.
"""

from __future__ import annotations

import ast
import base64
import importlib
import json
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
AGENTS = REPO / "agents"
MAX_TOP_LEVEL = 8  # issue 21: agents/*.py, __init__.py not counted
COMMANDS = ("evaluate", "study", "transfer", "rllib")  # python -m agents.<command> (README)


def _modules() -> dict[str, Path]:
    """Dotted name -> file, for every module and package of agents/."""
    out = {}
    for path in sorted(AGENTS.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        parts = path.relative_to(REPO).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _imports(name: str) -> set[str]:
    """The agents modules ``name`` imports anywhere in its file (top level, functions, TYPE_CHECKING
    blocks), each with the packages above it, whose ``__init__`` runs first."""
    package = name if _is_package(name) else name.rpartition(".")[0]
    targets: set[str] = set()
    for node in ast.walk(ast.parse(MODULES[name].read_text())):
        if isinstance(node, ast.Import):
            targets |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from the package, up level - 1
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                module = ".".join([*base, *([node.module] if node.module else [])])
            else:
                module = node.module or ""
            targets.add(module)
            targets |= {f"{module}.{a.name}" for a in node.names}  # a submodule, where it is one
    found = set()
    for target in targets:
        parts = target.split(".")
        found |= {".".join(parts[:i]) for i in range(1, len(parts) + 1)}
    found |= {".".join(name.split(".")[:i]) for i in range(1, len(name.split(".")))}
    return {t for t in found if t in MODULES and t != name}


GRAPH = {name: _imports(name) for name in MODULES}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_cycle():
    """The check below can fail: a three-module loop and a two-module one are found, a chain is
    not."""
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"e"}, "e": {"d"}, "f": {"a"}}
    assert _cycles(graph) == [["a", "b", "c"], ["d", "e"]]
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_at_most_eight_top_level_modules():
    """agents/ holds subpackages and at most 8 modules of its own (__init__.py not counted)."""
    top = sorted(p.stem for p in AGENTS.glob("*.py") if p.stem != "__init__")
    assert len(top) <= MAX_TOP_LEVEL, f"{len(top)} top-level modules: {top}"
    packages = sorted(p.parent.name for p in AGENTS.glob("*/__init__.py"))
    assert len(packages) >= 2, packages


def test_no_import_cycle():
    """No module of agents/ imports, through any chain, a module that imports it back."""
    assert _cycles(GRAPH) == [], "import cycles: " + "; ".join(
        " <-> ".join(c) for c in _cycles(GRAPH))


def test_top_level_modules_are_shared_helpers_or_commands():
    """A top-level module either imports nothing of agents (a helper every group uses, such as
    the CLI error path) or is a documented command delegating to one subpackage module; nothing
    in the subpackages imports a command module."""
    own = {n for n in MODULES if n.count(".") == 1 and not _is_package(n)}
    commands = set()
    for name in own:
        deps = {d for d in GRAPH[name] if d != "agents"}
        if deps:
            modules = {d for d in deps if not _is_package(d)}
            assert len(modules) == 1, f"{name} imports {sorted(deps)}"
            commands.add(name)
    assert {f"agents.{c}" for c in COMMANDS} <= commands, sorted(commands)
    for name, deps in GRAPH.items():
        if name.count(".") >= 2 or (name.count(".") == 1 and _is_package(name)):
            assert not deps & commands, f"{name} imports the command {sorted(deps & commands)}"


def test_documented_commands_stay_top_level_with_main():
    """``python -m agents.<command>`` (the README's four) finds a module whose code defines
    ``main``."""
    for command in COMMANDS:
        name = f"agents.{command}"
        assert name in MODULES and not _is_package(name), name
        delegates = {d for d in GRAPH[name] if not _is_package(d)}
        impl = next(iter(delegates)) if len(delegates) == 1 else name
        tree = ast.parse(MODULES[impl].read_text())
        assert any(isinstance(n, ast.FunctionDef) and n.name == "main" for n in tree.body), impl


def test_imported_commands_are_their_implementations():
    """Imported, ``agents.<command>`` is the implementation's module itself, so its names, and a
    monkeypatch through it, are the implementation's."""
    import agents.evaluate
    import agents.evaluation.evaluate
    import agents.rllib
    import agents.studies.study
    import agents.studies.transfer
    import agents.study
    import agents.transfer

    assert agents.evaluate.main is agents.evaluation.evaluate.main
    assert agents.study.main is agents.studies.study.main
    assert agents.transfer.main is agents.studies.transfer.main
    assert agents.rllib.__name__ == "agents.distributed.rllib"


def test_every_subpackage_documents_its_modules():
    """Each subpackage's docstring has a table naming every module in it."""
    for init in sorted(AGENTS.glob("*/__init__.py")):
        package = f"agents.{init.parent.name}"
        doc = ast.get_docstring(ast.parse(init.read_text())) or ""
        assert "|---|" in doc, f"{package}: no table in its docstring"
        for path in sorted(init.parent.glob("*.py")):
            if path.stem != "__init__":
                assert f":mod:`{package}.{path.stem}`" in doc, f"{package} lacks {path.stem}"


def test_repository_code_uses_the_new_module_names():
    """No import in agents/, train.py, tests/, benchmarks/ or docs/ names a module by the name it
    had before the subpackages (those names are kept only for old pickles)."""
    agents = importlib.import_module("agents")
    moved = set(getattr(agents, "MOVED", {}))
    files = [REPO / "train.py", *AGENTS.rglob("*.py")]
    for folder in ("tests", "benchmarks", "docs"):
        files += [p for p in (REPO / folder).rglob("*.py") if "_build" not in p.parts]
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            names = set()
            if isinstance(node, ast.Import):
                names = {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                names = {node.module, *(f"{node.module}.{a.name}" for a in node.names)}
            assert not names & moved, f"{path.relative_to(REPO)}:{node.lineno}: {names & moved}"


def _pickled_agents_objects() -> list[tuple[str, str, str]]:
    """(zip, key, serialized) for every value a committed model.zip pickled from agents."""
    out = []
    for path in sorted((REPO / "results").rglob("model.zip")):
        with zipfile.ZipFile(path) as z:
            if "data" not in z.namelist():
                continue
            data = json.loads(z.read("data"))
        for key, value in data.items():
            if (isinstance(value, dict) and ":serialized:" in value
                    and str(value.get("__module__", "")).startswith("agents")):
                out.append((str(path.relative_to(REPO)), key, value[":serialized:"]))
    return out


def test_committed_models_unpickle_to_the_moved_classes():
    """What committed model.zip files pickled by an old module name (the per-rod policy's class)
    unpickles to the class the code defines now, the same object."""
    cloudpickle = pytest.importorskip("cloudpickle")
    pickled = _pickled_agents_objects()
    if not pickled:
        pytest.skip("no committed model.zip pickles an agents class")
    for path, key, serialized in pickled:
        obj = cloudpickle.loads(base64.b64decode(serialized))  # committed by this repository
        module = importlib.import_module(obj.__module__)
        assert module.__name__ == obj.__module__ and module.__spec__.name == obj.__module__
        found = module
        for part in obj.__qualname__.split("."):
            found = getattr(found, part)
        assert found is obj, (path, key)
        assert obj.__module__.count(".") >= 2, f"{path} {key}: {obj.__module__} not moved"
