"""A Sphinx extension that lets autodoc read sar_gym's docstrings, which mix Google style with
Markdown: the env reference (``SAREnv``'s ``## Description`` ... ``## Version History``, which
``docs/_scripts/gen_env_pages.py`` also renders as MyST) and the module overviews use Markdown
headings, pipe tables and fenced code, and many docstrings write |x| for a norm.

autodoc parses every docstring as reStructuredText, where those are errors: a pipe table is a
line block ("Line block ends without a blank line"), |x| a substitution reference ("Undefined
substitution referenced"), ``[*centre, radius]`` or ``**kwargs`` an unclosed emphasis. So after
napoleon has turned the Google sections into fields, ``autodoc-process-docstring`` rewrites, in
the docstring's lines only (the sources are not touched):

* ``## Heading`` -> ``.. rubric:: Heading`` (a docstring cannot open sections);
* a pipe table (a header row, then a ``|---|`` rule) -> ``.. list-table::``;
* a fenced code block -> ``.. code-block::``;
* ``[text](https://...)`` -> an anonymous RST link;
* outside literals and roles, a ``|`` or a ``*`` that opens no emphasis -> escaped.

Literal blocks (after ``::``), directives' bodies and doctests are copied as they are.
"""

from __future__ import annotations

import re
from typing import Any

# Spans left alone: inline literals, roles and interpreted text, and links already in RST.
_PROTECTED = re.compile(r"``.+?``|:[\w:+.-]+:`[^`]*`|`[^`]+`_{0,2}")
# Emphasis and strong emphasis that close on the same line (RST's inline-markup rules, roughly).
_EMPHASIS = re.compile(r"(?<![\w\\*])(\*\*?)(?=\S)(?:.*?\S)?\1(?![\w*])")
_LINK = re.compile(r"\[([^\]\n]+)\]\((https?://[^)\s]+)\)")
_HEADING = re.compile(r"^(\s*)#{1,6}\s+(\S.*?)\s*#*\s*$")
_RULE = re.compile(r"^\s*\|?\s*:?-{3,}:?\s*(\|\s*:?-{3,}:?\s*)*\|?\s*$")
_CELL_SPLIT = re.compile(r"(?<!\\)\|")
# Directives whose bodies are code or maths, copied as they are.
_LITERAL_DIRECTIVE = re.compile(
    r"^\.\. (code-block|code|sourcecode|math|highlight|literalinclude|doctest|testcode|"
    r"parsed-literal)::")


def _escape_plain(text: str) -> str:
    """Escape ``|`` and stray ``*`` in text that holds no protected span."""
    kept: list[tuple[int, int]] = [m.span() for m in _EMPHASIS.finditer(text)]
    out = []
    for i, ch in enumerate(text):
        inside = any(a <= i < b for a, b in kept)
        escaped = i > 0 and text[i - 1] == "\\"
        if ch == "|" and not escaped:
            out.append("\\|")
        elif ch == "*" and not inside and not escaped:
            out.append("\\*")
        else:
            out.append(ch)
    return "".join(out)


def escape_inline(line: str) -> str:
    """One line of running text with its stray ``|`` and ``*`` escaped, Markdown links made
    RST links; literals, roles and a leading bullet ``* `` kept."""
    m = re.match(r"^(\s*)([*+-] )(.*)$", line)
    if m:  # a bullet item: keep the bullet
        return m[1] + m[2] + escape_inline(m[3])
    line = _LINK.sub(lambda k: f"`{k[1]} <{k[2]}>`__", line)
    out, pos = [], 0
    for k in _PROTECTED.finditer(line):
        out.append(_escape_plain(line[pos:k.start()]))
        text = k.group(0)
        if text.startswith("`") and not text.startswith("``") and not text.endswith("_"):
            text = "`" + text + "`"  # Markdown's `code`: an inline literal, as MyST reads it
        out.append(text)
        pos = k.end()
    out.append(_escape_plain(line[pos:]))
    return "".join(out)


def _cells(row: str) -> list[str]:
    row = row.strip()
    if row.startswith("|"):
        row = row[1:]
    if row.endswith("|") and not row.endswith("\\|"):
        row = row[:-1]
    return [c.strip() for c in _CELL_SPLIT.split(row)]


def _table(rows: list[str], indent: str) -> list[str]:
    """A Markdown pipe table (header, rule, body) as a list-table."""
    header = _cells(rows[0])
    body = [_cells(r) for r in rows[2:]]
    width = len(header)
    out = [f"{indent}.. list-table::", f"{indent}   :header-rows: 1", ""]
    for cells in [header, *body]:
        cells = (cells + [""] * width)[:width]
        for j, cell in enumerate(cells):
            lead = "* -" if j == 0 else "  -"
            text = escape_inline(cell) if cell else "\\ "
            out.append(f"{indent}   {lead} {text}")
    out.append("")
    return out


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def md_to_rst(lines: list[str]) -> list[str]:
    """The docstring's lines with its Markdown constructs rewritten as reStructuredText."""
    out: list[str] = []
    i, n = 0, len(lines)
    literal_from: int | None = None  # a literal block or a directive's body: indented deeper
    while i < n:
        line = lines[i]
        stripped = line.strip()
        if literal_from is not None:
            if not stripped or _indent(line) > literal_from:
                out.append(line)
                i += 1
                continue
            literal_from = None
        ind = line[:_indent(line)]
        if stripped.startswith("```"):
            lang = stripped[3:].strip() or "text"
            if out and out[-1].strip():
                out.append("")
            out += [f"{ind}.. code-block:: {lang}", ""]
            i += 1
            while i < n and not lines[i].strip().startswith("```"):
                body = lines[i][len(ind):] if lines[i].startswith(ind) else lines[i].lstrip()
                out.append(f"{ind}   {body}" if lines[i].strip() else "")
                i += 1
            i += 1  # the closing fence
            out.append("")
            continue
        heading = _HEADING.match(line)
        if heading and not stripped.startswith("#!"):
            if out and out[-1].strip():
                out.append("")
            out += [f"{heading[1]}.. rubric:: {heading[2]}", ""]
            i += 1
            continue
        if stripped.startswith("|") and i + 1 < n and _RULE.match(lines[i + 1]):
            rows = []
            while i < n and lines[i].strip().startswith("|"):
                rows.append(lines[i])
                i += 1
            if out and out[-1].strip():
                out.append("")
            out += _table(rows, ind)
            continue
        if stripped.startswith(">>>") or _LITERAL_DIRECTIVE.match(stripped):
            out.append(line)  # a doctest, or a directive whose body is code
            literal_from = _indent(line)
            i += 1
            continue
        if stripped.endswith("::") and not stripped.startswith(".."):
            out.append(escape_inline(line))  # a paragraph that opens a literal block
            literal_from = _indent(line)
            i += 1
            continue
        out.append(escape_inline(line))
        i += 1
    return out


def process_docstring(app: Any, what: str, name: str, obj: Any, options: Any,
                      lines: list[str]) -> None:
    """``autodoc-process-docstring``: rewrite sar_gym's docstrings in place."""
    if not name.startswith("sar_gym"):
        return
    lines[:] = md_to_rst(lines)


def setup(app: Any) -> dict[str, Any]:
    # after napoleon (priority 500), so that its fields and its escaped *args are in place
    app.connect("autodoc-process-docstring", process_docstring, priority=600)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
