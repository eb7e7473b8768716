"""How ``--help`` names things: the conventions of a plain command line, for every command in one place.

Typer writes a type where a command line writes a name (``--json <bool>``, ``{model}``,
``<float range> [x>=0.0]``). These classes show a flag alone (``--json``), an argument in capitals
(``MODEL``), an option with its metavar (``--timeout SECONDS``) or its name in capitals; ranges are still
enforced, with one error line. Typer builds the parameters, so the commands re-class them on request.
"""

from __future__ import annotations

import inspect
from typing import Any

import typer
from typer.core import TyperArgument, TyperCommand, TyperGroup, TyperOption


class _Argument(TyperArgument):
    """A positional argument named ``MODEL`` (or its metavar), ``...`` when it takes several values."""

    @property
    def display_name_raw(self) -> str:
        return self.metavar or (self.name or "").upper()

    def display_type_rich(self, ctx: Any) -> str | None:
        return None  # the name says what it is; the type column stays empty

    def _rich_display_name(self) -> str:
        return self.display_name_raw + ("..." if self.nargs != 1 else "")

    def _usage_display_name(self) -> str:
        name = self.display_name_raw if self.required else f"[{self.display_name_raw}]"
        return name + ("..." if self.nargs != 1 else "")

    def _get_number_range_help_str(self) -> str | None:
        return None


class _Option(TyperOption):
    """An option shown as ``--name VALUE``, a flag as ``--name`` alone."""

    def display_type_rich(self, ctx: Any) -> str | None:
        if self.is_flag or self.count:
            return None
        if self.metavar is not None:
            return self.metavar
        longs = [o for o in self.opts if o.startswith("--")] or list(self.opts)
        return longs[0].lstrip("-").replace("-", "_").upper()

    def _get_number_range_help_str(self) -> str | None:
        return None


METAVARS = {
    "N": "a whole number: a count, a size, a seed",
    "NUMBER": "a real number (a width, a threshold)",
    "SECONDS": "a time in seconds",
    "FILE": "a file to read or write",
    "DIR": "a folder",
    "PATH": "a file or a folder",
    "NAME": "one of the names its help lists",
    "LIST": "comma-separated values (or a range: --seeds 0-31)",
    "HOST:PORT": "a network address",
    "COLON": "a colon: colon0..colon3 or random:SEED",
    "PROPERTY": "a property file (.vnnlib/.vnnlib.gz/.toml) or a folder of them",
}
"""The names every option of every command shows for its value (``--timeout SECONDS``), one vocabulary:
what the value is, never the option's own name in capitals (``COUNT_TIMEOUT``) or a type."""


def reflow(text: str | None) -> str | None:
    """Join the lines of each paragraph of a docstring, so that the terminal wraps them, not the source."""
    if text is None:
        return None
    paragraphs = [" ".join(p.split()) for p in inspect.cleandoc(text).split("\n\n")]
    return "\n\n".join(p for p in paragraphs if p)


def _restyle(params: list[Any]) -> list[Any]:
    for param in params:
        if type(param) is TyperArgument:
            param.__class__ = _Argument
        elif type(param) is TyperOption:
            param.__class__ = _Option
    return params


class CliCommand(TyperCommand):
    """A Typer command whose help and usage line read like a plain command line's."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.help = reflow(self.help)

    def get_params(self, ctx: Any) -> list[Any]:
        return _restyle(super().get_params(ctx))


class CliGroup(TyperGroup):
    """A Typer group (``colonverify``, ``colonverify sim``) with the same help conventions."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.help = reflow(self.help)

    def get_params(self, ctx: Any) -> list[Any]:
        return _restyle(super().get_params(ctx))


class CliTyper(typer.Typer):
    """``typer.Typer`` whose groups and commands follow the help conventions of this module."""

    def __init__(self, **kwargs: Any) -> None:
        kwargs.setdefault("cls", CliGroup)
        super().__init__(**kwargs)

    def command(self, name: str | None = None, **kwargs: Any) -> Any:
        kwargs.setdefault("cls", CliCommand)
        return super().command(name, **kwargs)
