"""Human output on stdout: one console and tables that fit the width or become blocks, never cut.

A table is shown as columns only when every cell fits whole; otherwise each row becomes a block (its
key cells on one line, the others as ``header value`` pairs). The width is ``COLUMNS``, else the
terminal's, else 80 (a log reads as an 80-column terminal). No box edges: a row is one greppable line.
"""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from colonverify.paths import display_path

LOG_WIDTH = 80
"""The width when stdout is not a terminal and ``COLUMNS`` is not set."""

GAP = 2
"""Spaces between two columns."""


@dataclass(frozen=True)
class Column:
    """One table column: its header (``\\n`` splits it over lines), alignment, whether it names the row."""

    header: str
    justify: str = "left"
    key: bool = False
    """A key column identifies the row (model, property, group): in the block layout it heads the block."""


def output_width() -> int:
    """Columns available on stdout: ``COLUMNS``, else the terminal's, else ``LOG_WIDTH``."""
    columns = os.environ.get("COLUMNS", "")
    if columns.isdigit() and int(columns) > 0:
        return int(columns)
    if sys.stdout.isatty():
        try:
            return os.get_terminal_size(sys.stdout.fileno()).columns
        except OSError:
            pass
    return LOG_WIDTH


def stdout_console() -> Any:
    """The Rich console every command prints its results with (width: ``output_width``)."""
    from rich.console import Console

    return Console(width=output_width(), highlight=False)


def visible_width(text: str) -> int:
    """Cells ``text`` (Rich markup) takes on screen: its widest line."""
    from rich.text import Text

    return max((Text.from_markup(line).cell_len for line in text.split("\n")), default=0)


def table_width(columns: Sequence[Column], rows: Sequence[Sequence[str]]) -> int:
    """Cells the column layout needs: each column as wide as its widest header line or cell, plus gaps."""
    widths = [
        max([visible_width(c.header), *(visible_width(row[i]) for row in rows)])
        for i, c in enumerate(columns)
    ]
    return sum(widths) + GAP * (len(widths) - 1)


def print_title(console: Any, text: str) -> None:
    """A title or note line (markup allowed), wrapped at spaces to the console's width, no trailing blanks."""
    from rich.text import Text

    for line in Text.from_markup(text).wrap(console, console.width, overflow="fold"):
        line.rstrip()
        console.print(line, soft_wrap=True)


def print_table(
    console: Any, title: str | None, columns: Sequence[Column], rows: Sequence[Sequence[str]], *,
    width: int | None = None,
) -> None:  # fmt: skip
    """``rows`` (Rich markup, values escaped) under ``title``: as columns if they fit, else as blocks."""
    limit = width if width is not None else console.width
    if title:
        print_title(console, title)
    if table_width(columns, rows) <= limit:
        _print_stripped(console, _column_layout(columns, rows), limit)
    else:
        for row in rows:
            for line in _block(columns, row, limit):
                print_title(console, line)


def _print_stripped(console: Any, renderable: Any, width: int) -> None:
    """``renderable`` line by line without the padding Rich puts after a row's last cell (logs stay clean)."""
    from rich.segment import Segment, Segments

    for line in console.render_lines(renderable, console.options.update(width=width), pad=False):
        while line and not line[-1].text.strip() and not line[-1].control:
            line.pop()
        if line:
            last = line[-1]
            line[-1] = Segment(last.text.rstrip(), last.style, last.control)
        console.print(Segments([*line, Segment.line()]), end="")


def _column_layout(columns: Sequence[Column], rows: Sequence[Sequence[str]]) -> Any:
    from rich import box
    from rich.table import Table

    table = Table(
        box=box.SIMPLE_HEAD, show_edge=False, pad_edge=False, padding=(0, GAP - 1, 0, 0), header_style="bold"
    )
    for c in columns:
        table.add_column(c.header, justify=c.justify, no_wrap=True)  # type: ignore[arg-type]
    for row in rows:
        table.add_row(*row)
    return table


def _block(columns: Sequence[Column], row: Sequence[str], width: int) -> list[str]:
    """One row as lines: the key cells, then ``header value`` pairs wrapped at ``width`` (never split)."""
    keys = [cell for c, cell in zip(columns, row, strict=True) if c.key and cell]
    lines = ["  ".join(keys)] if keys else []
    indent = "    "
    current = indent
    for c, cell in zip(columns, row, strict=True):
        if c.key or not _strip(cell):
            continue
        label = " ".join(c.header.split())
        if "\n" in cell:  # a multi-line value (a grid, a list): its own lines under its label
            if current.strip():
                lines.append(current.rstrip())
            lines.append(f"{indent}{label}:")
            lines.extend(f"{indent}  {line}" for line in cell.split("\n"))
            current = indent
            continue
        pair = f"{label} {cell}"
        if current.strip() and visible_width(current + "   " + pair) > width:
            lines.append(current.rstrip())
            current = indent
        current += ("   " if current.strip() else "") + pair
    if current.strip():
        lines.append(current.rstrip())
    return lines


def _strip(cell: str) -> str:
    """A cell without markup and spaces ('' for an empty or ``-`` cell is kept: ``-`` is a value)."""
    return re.sub(r"\[[^\]]*\]", "", cell).strip()


def common_prefix_labels(names: Sequence[str]) -> tuple[list[str], str]:
    """Short column labels for ``names``: without the prefix they all share up to a separator (``theta_``
    of ``theta_up``, ``theta_down``), and that prefix; the names as they are when stripping would leave an
    empty or a repeated label, or when there is only one name."""
    if len(names) < 2:
        return list(names), ""
    prefix = os.path.commonprefix(list(names))
    cut = max(prefix.rfind(sep) for sep in "_-./: ") + 1
    prefix = prefix[:cut]
    labels = [n[len(prefix) :] for n in names]
    if not prefix or any(not label for label in labels) or len(set(labels)) != len(labels):
        return list(names), ""
    return labels, prefix


def model_names(paths: Sequence[Any]) -> tuple[list[str], str]:
    """How a table names model files: relative to the folder they share (unique, short), and that folder
    as the user would type it ('' when they share none, or for a single model: then its path in full)."""
    shown = [display_path(p) for p in paths]
    if len(shown) < 2:
        return shown, ""
    try:
        root = os.path.commonpath([str(Path(s).parent) for s in shown])
    except ValueError:  # absolute and relative paths mixed
        return shown, ""
    if root in ("", "."):
        return shown, ""
    names = [os.path.relpath(s, root) for s in shown]
    if len(set(names)) != len(names):
        return shown, ""
    return names, root.rstrip("/") + "/"


def stderr_progress(*columns: Any, quiet: bool = False) -> Any:
    """A transient Rich progress bar on stderr, shown only on a terminal: a log or a pipe gets no bar and
    no stray blank line (``quiet``: none either, e.g. under ``--json`` or ``--no-progress``)."""
    from rich.console import Console
    from rich.progress import Progress

    console = Console(stderr=True)
    return Progress(*columns, console=console, transient=True, disable=quiet or not console.is_terminal)
