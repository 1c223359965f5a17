"""Plain terminal text from a reST docstring: the ``--help`` description of a command.

Command descriptions are module docstrings written in reST. :func:`plain_help` turns
one into text a terminal shows as is (``argparse.RawDescriptionHelpFormatter``):

* inline markup goes: ````literal```` → ``literal``, ``:mod:`x.y``` → ``x.y``,
  ``:class:`~x.Y``` → ``Y``, ``:func:`title <x.f>``` → ``title``, ```text``` → ``text``,
  ``*emphasis*`` and ``**strong**`` → their text;
* paragraphs are filled to the width argparse fills to (terminal columns − 2);
* bullet and enumerated list items (``*``, ``-``, ``+``, ``1.``, ``#.``) are filled with
  a hanging indent; a section title's underline is dropped;
* a literal block (the indented lines after ``::``) keeps its lines, the ``::``
  becomes ``:``; a simple table (``===`` rules) keeps its rows, columns re-aligned.

``gyro-ident`` passes the description and epilog of every sub-command through it
(:func:`gyro_ident.cli.main.build_parser`).
"""

from __future__ import annotations

import inspect
import itertools
import re
import shutil
import textwrap

__all__ = ["help_width", "plain_help", "strip_markup"]

_LITERAL = re.compile(r"``(.+?)``", re.S)
_ROLE = re.compile(r":(?:[a-zA-Z]+:)?[a-zA-Z]+:`([^`]+)`")
_INTERPRETED = re.compile(r"`([^`]+)`_{0,2}")
_STRONG = re.compile(r"(?<![\w*])\*\*(?=\S)(.+?)(?<=\S)\*\*(?![\w*])")
_EMPHASIS = re.compile(r"(?<![\w*/])\*(?=[^\s*])(.+?)(?<=[^\s*])\*(?![\w*/])")
_ITEM = re.compile(r"([*+-]|\d+[.)]|#\.)\s+")
_RULE = re.compile(r"[=\-~^\"'`#*+]{3,}")
_TABLE_RULE = re.compile(r"=+( +=+)+")


def help_width() -> int:
    """The width argparse fills help text to: terminal columns − 2 (at least 11)."""
    return max(shutil.get_terminal_size().columns - 2, 11)


def _role_text(target: str) -> str:
    """The shown text of a role's content: ``title <target>`` → title, ``~a.b`` → b."""
    target = " ".join(target.split())
    titled = re.fullmatch(r"(.+?)\s*<[^<>]+>", target)
    if titled:
        return titled.group(1)
    target = target.replace(" ", "")  # a dotted name wrapped over two lines
    if target.startswith("~"):
        return target[1:].rsplit(".", 1)[-1]
    return target.removeprefix("!")


def _strip_non_literal(text: str) -> str:
    text = _ROLE.sub(lambda m: _role_text(m.group(1)), text)
    text = _INTERPRETED.sub(lambda m: _role_text(m.group(1)), text)
    text = _STRONG.sub(r"\1", text)
    return _EMPHASIS.sub(r"\1", text)


def strip_markup(text: str) -> str:
    """``text`` without reST inline markup (literals, roles, interpreted text, emphasis);
    line breaks are kept, the content of a literal is left as it is."""
    out: list[str] = []
    pos = 0
    for m in _LITERAL.finditer(text):
        out.append(_strip_non_literal(text[pos:m.start()]))
        out.append(m.group(1))
        pos = m.end()
    out.append(_strip_non_literal(text[pos:]))
    return "".join(out)


def _blocks(lines: list[str]) -> list[list[str]]:
    """Runs of non-blank lines."""
    blocks: list[list[str]] = []
    current: list[str] = []
    for line in lines:
        if line.strip():
            current.append(line)
        elif current:
            blocks.append(current)
            current = []
    if current:
        blocks.append(current)
    return blocks


def _fill(text: str, width: int, first: str = "", rest: str = "") -> str:
    return textwrap.fill(" ".join(text.split()), width=width, initial_indent=first,
                         subsequent_indent=rest, break_long_words=False,
                         break_on_hyphens=False)


def _list_items(block: list[str]) -> list[tuple[str, str]] | None:
    """(marker, text) of every item if ``block`` is a list, else None."""
    items: list[tuple[str, list[str]]] = []
    for line in block:
        m = _ITEM.match(line)
        if m:
            items.append((m.group(1), [line[m.end():]]))
        elif items and line[:1].isspace():
            items[-1][1].append(line.strip())
        else:
            return None
    return [(marker, " ".join(text)) for marker, text in items]


def _cells(line: str, starts: list[int]) -> list[str]:
    """The cells of a table row: split at the column starts of the rule, a boundary moved
    past a word that runs over it."""
    cuts: list[int] = []
    for b in starts[1:]:
        b = max(b, cuts[-1] if cuts else 0)
        while 0 < b < len(line) and not line[b - 1].isspace() and not line[b].isspace():
            b += 1
        cuts.append(b)
    bounds = [0, *cuts, len(line)]
    return [line[a:b].strip() for a, b in itertools.pairwise(bounds)]


def _table(block: list[str]) -> str:
    """A simple table (``===`` rules) without markup, its columns re-aligned."""
    rule = next(line for line in block if _TABLE_RULE.fullmatch(line.strip()))
    starts = [m.start() for m in re.finditer(r"=+", rule)]
    rows: list[list[str] | None] = []  # None: a rule
    for line in block:
        if _TABLE_RULE.fullmatch(line.strip()):
            rows.append(None)
        else:
            rows.append([strip_markup(c) for c in _cells(line.rstrip(), starts)])
    widths = [max([len(r[i]) for r in rows if r is not None] + [1]) for i in range(len(starts))]
    out = []
    for r in rows:
        if r is None:
            out.append("  ".join("=" * w for w in widths))
        else:
            out.append("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    return "\n".join(out)


def _paragraph(block: list[str], width: int, literal: bool) -> tuple[str, bool]:
    """One block as text; whether the next block is a literal block (after ``::``)."""
    if literal and all(line[:1].isspace() for line in block):
        return "\n".join(line.rstrip() for line in block), True
    if (len(block) >= 2 and not block[0][:1].isspace() and _RULE.fullmatch(block[1].strip())
            and len(block[1].strip()) >= len(block[0].strip())):  # a section title
        title = strip_markup(block[0].strip())
        if len(block) == 2:
            return title, False
        rest, opens = _paragraph(block[2:], width, False)
        return f"{title}\n\n{rest}", opens
    if any(_TABLE_RULE.fullmatch(line.strip()) for line in block):
        return _table(block), False
    joined = " ".join(line.strip() for line in block)
    opens_literal = joined.endswith("::")
    if opens_literal:
        joined = joined[:-2].rstrip() + ("" if joined[:-2].rstrip().endswith(":") else ":")
    items = _list_items(block)
    if items is not None:
        text = "\n".join(_fill(strip_markup(body), width, f"{marker} ", " " * (len(marker) + 1))
                         for marker, body in items)
        return text, opens_literal
    return _fill(strip_markup(joined), width), opens_literal


def plain_help(doc: str | None, width: int | None = None) -> str | None:
    """The plain-text form of the reST docstring ``doc`` (see the module docstring).

    Parameters
    ----------
    doc
        A docstring (indentation as written; it is cleaned like :func:`inspect.cleandoc`).
    width
        Fill width; default :func:`help_width`.

    Returns
    -------
    str or None
        Paragraphs separated by one blank line; None when ``doc`` is None.
    """
    if doc is None:
        return None
    fill_to = help_width() if width is None else width
    parts: list[str] = []
    literal = False
    for block in _blocks(inspect.cleandoc(doc).splitlines()):
        text, literal = _paragraph(block, fill_to, literal)
        parts.append(text)
    return "\n\n".join(parts)
