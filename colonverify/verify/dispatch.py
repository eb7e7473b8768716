"""An engine by name: the registry's entry point (``colonverify.engines``) imported as its function."""

from __future__ import annotations

import importlib
from collections.abc import Callable

from colonverify.engines import ENGINES, METHODS
from colonverify.errors import UsageError
from colonverify.network import Network
from colonverify.properties.property import Property
from colonverify.verify.common import Deadline, VerifyOptions
from colonverify.verify.engine_result import EngineResult

EngineFn = Callable[[Network, Property, VerifyOptions, Deadline], EngineResult]


def engine(name: str) -> EngineFn:
    """The engine function registered under ``name``."""
    if name not in ENGINES:
        raise UsageError(f"unknown method {name!r} (choose from {', '.join(METHODS)})")
    module, _, fn = ENGINES[name].entry.partition(":")
    return getattr(importlib.import_module(module), fn)
