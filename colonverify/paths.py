"""How paths are written in every output: relative to the current directory when the file lies below it,
absolute otherwise, with ``/`` separators, so a path can be copied from any output to the prompt.
"""

from __future__ import annotations

import os
from pathlib import Path


def display_path(path: str | os.PathLike[str]) -> str:
    """The path as the user would type it from the current directory."""
    absolute = Path(os.path.abspath(os.fspath(path)))
    cwd = Path(os.path.abspath(os.getcwd()))
    try:
        return absolute.relative_to(cwd).as_posix()
    except ValueError:
        return absolute.as_posix()
