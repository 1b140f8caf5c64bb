"""What the page generators share: writing a generated page only when it changed (so that
Sphinx's incremental build rebuilds only what did), and dropping the pages of what is gone."""

from __future__ import annotations

from pathlib import Path


def write(path: Path, text: str) -> None:
    """``text`` (ending in one newline) into ``path``, unless it already holds it."""
    text = text.rstrip() + "\n"
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


def drop_stale(out: Path, written: list[Path]) -> None:
    """Remove the pages in ``out`` that this build did not write (an id no longer registered,
    a result no longer committed), keeping its ``index.md``."""
    keep = {p.name for p in written} | {"index.md"}
    for stale in out.glob("*.md"):
        if stale.name not in keep:
            stale.unlink()
