"""Exception hierarchy: every user-facing failure is a ColonverifyError naming what, where and how to fix
(the CLI prints it as one ``error: ...`` line and exits 2).
"""

from __future__ import annotations

from pathlib import Path


class ColonverifyError(Exception):
    """Base class of all errors a user can act on."""


class InputFileError(ColonverifyError):
    """A user-supplied file is missing, unreadable or malformed; the message starts with its path."""

    def __init__(self, path: str | Path | None, message: str, line: int | None = None) -> None:
        self.path = None if path is None else str(path)
        self.line = line
        where = self.path or "<input>"
        if line is not None:
            where = f"{where}:{line}"
        self.detail = message
        super().__init__(f"{where}: {message}")


class ModelLoadError(InputFileError):
    """A model file cannot be read or converted into a Network."""


class UnsupportedLayerError(ModelLoadError):
    """A model uses operators outside the supported ReLU-MLP subset (all of them are listed at once)."""


class PropertyParseError(InputFileError):
    """A property file (VNN-LIB or TOML) is malformed or does not fit the network."""


class SolverUnavailable(ColonverifyError):
    """An optional dependency needed by the chosen engine is not installed."""


class UsageError(ColonverifyError):
    """A command-line option has a value that cannot be used."""
