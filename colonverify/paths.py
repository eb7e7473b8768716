"""How paths are written in every output: relative to the current directory when the file lies below it,
absolute otherwise, with ``/`` separators, so a path can be copied from any output to the prompt.
"""

from __future__ import annotations

import os
import re
from pathlib import Path


def display_path(path: str | os.PathLike[str]) -> str:
    """The path as the user would type it from the current directory."""
    absolute = Path(os.path.abspath(os.fspath(path)))
    cwd = Path(os.path.abspath(os.getcwd()))
    try:
        return absolute.relative_to(cwd).as_posix()
    except ValueError:
        return absolute.as_posix()


_UNSAFE = re.compile(r"[^\w.+\-\[\]()=,@]")


def file_stem(name: str) -> str:
    """``name`` (a property's, from its file) as one file name in a folder: every character that could
    make it a path or a hidden file (a separator, ``..``, a leading dot, control characters) becomes
    ``_``, so a certificate or an export is written where it was asked for."""
    stem = _UNSAFE.sub("_", name)[:200]
    return "_" + stem[1:] if stem[:1] in ("", ".") else stem
