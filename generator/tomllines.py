r"""Where each key of a TOML document is written: line numbers for the pattern spec's messages.

:mod:`tomllib` gives values, not positions; :func:`key_lines` reads the
text once more for the line of every key path (table headers, array-of-tables
entries numbered from 0, dotted keys), skipping over values that span lines,
so :mod:`depthfix.generator.spec` can say ``file:line: key.path: what``.

>>> key_lines("a = 1\n[[feature]]\nradius_mm = 2\n")[("feature", 0, "radius_mm")]
3
"""

from __future__ import annotations

import re
from typing import Any

__all__ = ["dotted", "key_line", "key_lines", "long_number_line"]

_HEADER = re.compile(r"^\[\[\s*([^\]]+?)\s*\]\]|^\[\s*([^\]]+?)\s*\]")
_KEY = re.compile(r"""^((?:[A-Za-z0-9_-]+|"[^"]*"|'[^']*')(?:\s*\.\s*(?:[A-Za-z0-9_-]+|"[^"]*"|'[^']*'))*)\s*=""")


def _split_key(text: str) -> tuple[str, ...]:
    parts = re.findall(r"""[A-Za-z0-9_-]+|"[^"]*"|'[^']*'""", text)
    return tuple(p.strip("\"'") for p in parts)


def key_lines(text: str) -> dict[tuple[Any, ...], int]:
    """Map each key path of a TOML document to the line it is written on (1-based).

    Array-of-tables entries are numbered from 0 (``("feature", 2, "radius_mm")``).
    Values that span lines (arrays, multi-line strings) are skipped over.
    """
    lines: dict[tuple[Any, ...], int] = {}
    prefix: tuple[Any, ...] = ()
    counters: dict[tuple[str, ...], int] = {}
    depth = 0
    in_triple: str | None = None
    for n, raw in enumerate(text.splitlines(), 1):
        rest = raw.strip()
        if in_triple is None and depth == 0:
            if not rest or rest.startswith("#"):
                continue
            m = _HEADER.match(rest)
            if m:
                if m.group(1):
                    name = _split_key(m.group(1))
                    idx = counters.get(name, 0)
                    counters[name] = idx + 1
                    prefix = (*name, idx)
                else:
                    prefix = _split_key(m.group(2))
                lines.setdefault(prefix, n)
                continue
            k = _KEY.match(rest)
            if not k:
                continue
            lines.setdefault((*prefix, *_split_key(k.group(1))), n)
            rest = rest[k.end():]
        depth, in_triple = _scan(rest, depth, in_triple)
    return lines


def _scan(text: str, depth: int, in_triple: str | None) -> tuple[int, str | None]:
    """Bracket depth and open triple-quote after ``text`` (strings and comments skipped)."""
    i = 0
    while i < len(text):
        if in_triple:
            j = text.find(in_triple, i)
            if j < 0:
                return depth, in_triple
            i, in_triple = j + 3, None
            continue
        c = text[i]
        if text.startswith(('"""', "'''"), i):
            in_triple = text[i:i + 3]
            i += 3
            continue
        if c in "\"'":
            j = i + 1
            while j < len(text) and text[j] != c:
                j += 2 if c == '"' and text[j] == "\\" else 1
            i = j + 1
            continue
        if c == "#":
            break
        depth += (c in "[{") - (c in "]}")
        i += 1
    return max(depth, 0), in_triple


def long_number_line(text: str) -> int:
    """The line of the first run of more than 4300 digits (what Python's ``int()`` refuses), or 1."""
    m = re.search(r"\d{4301,}", text.replace("_", ""))
    return text.replace("_", "").count("\n", 0, m.start()) + 1 if m else 1


def key_line(lines: dict[tuple[Any, ...], int], path: tuple[Any, ...]) -> int:
    """The line of ``path`` in :func:`key_lines`' map: its own, else its nearest enclosing key's, else 1.

    >>> key_line({("feature", 0): 7}, ("feature", 0, "radius_mm"))
    7
    """
    for n in range(len(path), 0, -1):
        if path[:n] in lines:
            return lines[path[:n]]
    return 1


def dotted(path: tuple[Any, ...]) -> str:
    """A key path as written in messages.

    >>> dotted(("feature", 2, "radius_mm")), dotted(())
    ('feature[2].radius_mm', '(top level)')
    """
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"
