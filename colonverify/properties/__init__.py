"""Property formats (VNN-LIB, friendly TOML) and the one normal form they parse into."""

from __future__ import annotations

import math
import os
from pathlib import Path

from colonverify.errors import PropertyParseError
from colonverify.observation import SIDES
from colonverify.properties.actions import presentation_key
from colonverify.properties.property import Box, HalfSpaces, Property, Region
from colonverify.properties.toml import read_toml
from colonverify.properties.vnnlib import read_vnnlib

__all__ = [
    "Box", "HalfSpaces", "Property", "Region", "default_property_paths", "load_properties", "load_property",
    "check_fits",
]  # fmt: skip

PROPERTY_SUFFIXES = (".vnnlib", ".vnnlib.gz", ".toml")


def load_property(path: str | os.PathLike[str]) -> Property:
    """Read a ``.vnnlib``, ``.vnnlib.gz`` or ``.toml`` property file.

    Raises:
        TypeError: ``path`` is not a path (str or os.PathLike).
        PropertyParseError: the file is missing or not a valid property.
    """
    if not isinstance(path, str | os.PathLike):
        raise TypeError(f"load_property() takes a file path (str or os.PathLike), got {type(path).__name__}")
    path = Path(path)
    if not path.is_file():
        raise PropertyParseError(path, "no such property file" if not path.exists() else "not a file")
    suffix = property_suffix(path)
    if suffix in (".vnnlib", ".vnnlib.gz"):
        return read_vnnlib(path)
    if suffix == ".toml":
        return read_toml(path)
    raise PropertyParseError(
        path, f"unknown property format {path.suffix!r} (expected .vnnlib, .vnnlib.gz or .toml)"
    )


def property_suffix(path: Path) -> str:
    """The format suffix of a property file, case-insensitive: ``.vnnlib``, ``.vnnlib.gz``, ``.toml``."""
    name = path.name.lower()
    for suffix in (".vnnlib.gz", ".vnnlib", ".toml"):
        if name.endswith(suffix):
            return suffix
    return path.suffix.lower()


SHIPPED_GRIDS = {16: ".", 64: "grid8"}
"""Network input size -> folder of ``data/properties`` holding the four colon properties for it."""


def default_property_paths(n_inputs: int = 16, model: str | Path | None = None) -> list[Path]:
    """The four shipped colon safety properties (VNN-LIB form) for a network with ``n_inputs`` inputs.

    Raises:
        PropertyParseError: no properties are shipped for that input size (naming ``model``).
    """
    if n_inputs not in SHIPPED_GRIDS:
        shipped = " or ".join(f"{n} ({math.isqrt(n)}x{math.isqrt(n)})" for n in SHIPPED_GRIDS)
        raise PropertyParseError(
            model,
            f"the network has {n_inputs} inputs, and the shipped colon properties are for {shipped} "
            "inputs: give the properties to check with -p",
        )
    root = _shipped_root() / SHIPPED_GRIDS[n_inputs]
    return [root / f"theta_{side}.vnnlib" for side in SIDES]


def load_properties(
    paths: list[Path] | None, n_inputs: int = 16, model: str | Path | None = None
) -> list[tuple[Path, Property]]:
    """Read property files; a folder means its ``*.vnnlib``/``*.toml`` files (the same property in both
    formats read once); default: the shipped four for a network with ``n_inputs`` inputs."""
    if not paths:
        paths = default_property_paths(n_inputs, model)
    loaded: list[tuple[Path, Property]] = []
    for p in paths:
        p = Path(p)
        if not p.is_dir():
            loaded.append((p, load_property(p)))
            continue
        found = sorted(
            (q for q in p.iterdir() if property_suffix(q) in PROPERTY_SUFFIXES and q.is_file()),
            key=lambda q: (q.name[: -len(property_suffix(q))], PROPERTY_SUFFIXES.index(property_suffix(q))),
        )
        if not found:
            raise PropertyParseError(p, "folder holds no .vnnlib or .toml property files")
        seen: set[str] = set()
        in_folder = []
        for q in found:
            prop = load_property(q)
            if prop.fingerprint() not in seen:
                seen.add(prop.fingerprint())
                in_folder.append((q, prop))
        loaded.extend(sorted(in_folder, key=lambda item: presentation_key(item[1])))
    return loaded


def check_distinct_names(props: list[tuple[Path, Property]]) -> None:
    """PropertyParseError if two different properties share a name (as a file name: ``paths.file_stem``):
    the name keys the tables, the certificate files and the exports, so one would hide the other."""
    from colonverify.paths import file_stem

    seen: dict[str, tuple[Path, Property]] = {}
    for path, prop in props:
        first = seen.setdefault(file_stem(prop.name), (path, prop))
        if first[1] is not prop and first[1].fingerprint() != prop.fingerprint():
            raise PropertyParseError(
                path,
                f"property {prop.name!r} has the name of another property, {first[0]}: rename one (the name "
                "keys the results, certificates and exports)",
            )


def _shipped_root() -> Path:
    """The folder of the shipped default properties (``data/properties``, all grids below it)."""
    return Path(__file__).resolve().parent.parent / "data" / "properties"


def is_shipped(source: str | Path | None) -> bool:
    """Whether a property was read from the shipped defaults (links not followed: a path the user typed
    through the repository's ``properties/`` link is the user's file)."""
    if source is None:
        return False
    return Path(os.path.abspath(source)).is_relative_to(_shipped_root())


def check_fits(prop: Property, n_inputs: int, n_outputs: int, model: str | Path | None = None) -> None:
    """Raise PropertyParseError if the property's variable counts differ from the network's (about
    ``model``, with ``-p`` as the way out, for a shipped default property: not the user's file to fix)."""
    if (prop.n_inputs, prop.n_outputs) != (n_inputs, n_outputs):
        if model is not None and is_shipped(prop.source):
            has = [f"{n_inputs} inputs"] if prop.n_inputs != n_inputs else []
            has += [f"{n_outputs} outputs"] if prop.n_outputs != n_outputs else []
            side = math.isqrt(prop.n_inputs)
            raise PropertyParseError(
                model,
                f"the model has {' and '.join(has)}, but the default colon properties need "
                f"{prop.n_inputs} inputs ({side}x{side} observation) and {prop.n_outputs} outputs "
                f"({prop.n_outputs} action scores); give -p PROPERTY for another network",
            )
        which = f"the network {model}" if model is not None else "the network"
        raise PropertyParseError(
            prop.source,
            f"property declares {prop.n_inputs} inputs and {prop.n_outputs} outputs, "
            f"but {which} has {n_inputs} inputs and {n_outputs} outputs",
        )
