"""Sphinx configuration of sar_gym's documentation (Sphinx + MyST + Furo, as Gymnasium's).

Build: ``python -m sphinx -W --keep-going -b html docs docs/_build/html``.

The environment pages (``environments/``) and the results pages (``results/``) are generated
at every build, before Sphinx reads anything, by ``_scripts/gen_env_pages.py`` (from each
registered id's ``SAREnv`` docstring, its task's docstring, ``sar_spec`` and live spaces) and
``_scripts/gen_results.py`` (from the committed ``results/**/study.json`` and ``report.json``),
so they cannot go stale; both folders are git-ignored. The GIFs are committed
(``_static/gifs/``, made once by ``_scripts/gen_gifs.py``: rendering is slow).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path[:0] = [str(DOCS / "_ext"), str(DOCS / "_scripts")]


def _import_sar_gym() -> Any:
    """The installed sar_gym (an editable install is the checkout itself). Run from the
    repository root after a plain ``pip install .``, the checkout's ``sar_gym/``, which holds
    no compiled ``_core``, would shadow it: then look past the checkout."""
    try:
        import sar_gym
    except ImportError:
        sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != ROOT]
        for name in [m for m in sys.modules if m == "sar_gym" or m.startswith("sar_gym.")]:
            del sys.modules[name]
        import sar_gym
    return sar_gym


sar_gym = _import_sar_gym()

# -- Project -----------------------------------------------------------------------------------
project = "sar_gym"
author = "sar_gym developers"
copyright = "sar_gym developers, MIT licence"
release = sar_gym.__version__
version = ".".join(release.split(".")[:2])

# -- General -----------------------------------------------------------------------------------
extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "sphinx.ext.mathjax",
    "md_docstrings",  # _ext/: the Markdown in sar_gym's docstrings, as RST for autodoc
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
root_doc = "index"
exclude_patterns = ["_build", "_scripts", "_ext", "Thumbs.db", ".DS_Store", "README.md"]
# `x` in an RST docstring is code, as it is in Markdown (and as the docstrings mean it)
default_role = "literal"
pygments_style = "sphinx"
pygments_dark_style = "monokai"

# -- MyST --------------------------------------------------------------------------------------
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist", "attrs_inline"]
myst_heading_anchors = 3  # [..](#a-heading) links, as on GitHub

# -- autodoc -----------------------------------------------------------------------------------
autodoc_member_order = "bysource"
autodoc_typehints = "description"  # the long numpy annotations read better below than inline
autodoc_typehints_format = "short"
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_preserve_defaults = True
# sar_gym's core needs none of these; the faces that do (SB3VecEnv, the per-rod PettingZoo env,
# the renderer) import them lazily. autodoc always mocks them: the build is the same with or
# without the extras (Read the Docs installs only [docs]), and it does not import torch.
autodoc_mock_imports = ["stable_baselines3", "torch", "pettingzoo", "supersuit", "pygame"]
napoleon_google_docstring = True
napoleon_numpy_docstring = False
# Attributes as :ivar: fields: a NamedTuple's fields are members too, and an ``.. attribute::``
# per field would describe them twice
napoleon_use_ivar = True

# -- HTML (Furo) -------------------------------------------------------------------------------
html_theme = "furo"
html_title = f"sar_gym {release}"
html_static_path = ["_static"]
html_css_files = ["sar_gym.css"]
# no source_repository: the project has no public address yet (add it for "edit this page")
html_theme_options = {"navigation_with_keys": True}
html_show_sourcelink = False


# The modules of the API reference (api/<name>.rst): where a top-level export is documented.
API_MODULES = ("envs", "wrappers", "baselines", "scenarios", "conditions", "geometry", "dynamics",
               "graph", "simulate", "control")


def exports_table() -> str:
    """api/exports.inc: each name of ``sar_gym.__all__`` and where the reference documents it
    (the module of API_MODULES whose ``__all__`` holds the same object), as a list-table."""
    import importlib
    import inspect

    rows = []
    for name in sar_gym.__all__:
        obj = getattr(sar_gym, name)
        if inspect.ismodule(obj):
            short = obj.__name__.removeprefix("sar_gym.")
            ref = f":mod:`{obj.__name__}`" if short in API_MODULES else f"``{obj.__name__}``"
            what = "module"
        else:
            home = next((f"sar_gym.{m}" for m in API_MODULES
                         if getattr(importlib.import_module(f"sar_gym.{m}"), name, None) is obj
                         and name in getattr(importlib.import_module(f"sar_gym.{m}"),
                                             "__all__", ())), "sar_gym")
            role = "class" if inspect.isclass(obj) else "func"
            ref = f":{role}:`{home}.{name}`"
            what = "class" if inspect.isclass(obj) else "function"
        doc = "\n".join(line for line in (inspect.getdoc(obj) or "").splitlines()
                        if not line.startswith("#"))  # a Markdown docstring's headings
        summary = doc.strip().split("\n\n")[0].replace("\n", " ")
        summary = summary.split(". ")[0].rstrip(".") + "."
        rows.append((f"``sar_gym.{name}``", what, ref, summary))
    lines = [".. list-table::", "   :header-rows: 1", "   :widths: 20 10 30 40", "",
             "   * - name", "     - kind", "     - documented as", "     - summary"]
    from md_docstrings import escape_inline

    for cells in rows:
        lines.append(f"   * - {cells[0]}")
        lines += [f"     - {escape_inline(c)}" for c in cells[1:]]
    return "\n".join(lines) + "\n"


def _write(path: Path, text: str) -> None:
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


def _generate(app: Any) -> None:
    """Write the generated pages before Sphinx looks for its sources."""
    import gen_env_pages
    import gen_results

    gen_env_pages.main(DOCS / "environments")
    gen_results.main(ROOT / "results", DOCS / "results")
    _write(DOCS / "api" / "exports.inc", exports_table())


def setup(app: Any) -> None:
    app.connect("builder-inited", _generate)
