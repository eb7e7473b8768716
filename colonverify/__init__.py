"""colonverify: train, formally verify and select ReLU policies for safe autonomous colonoscopy navigation.

Public API::

    from colonverify import VerifyOptions, load_model, load_property, verify
    model = load_model("models/pool/lppo/lppo_colon3_s000.onnx")
    verdict = verify(model, load_property("properties/theta_up.vnnlib"), VerifyOptions(method="auto"))
    verdict.status, verdict.counterexample
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

from colonverify.version import __version__

_PUBLIC = {
    "Affine": "colonverify.network",
    "Network": "colonverify.network",
    "load_model": "colonverify.loaders",
    "load_network": "colonverify.loaders",
    "load_properties": "colonverify.properties",
    "load_property": "colonverify.properties",
    "Status": "colonverify.verify",
    "Verdict": "colonverify.verify",
    "VerifyOptions": "colonverify.verify",
}
"""The public API, imported on first use (PEP 562): ``import colonverify`` loads neither numpy nor an
engine, so the command line can set thread defaults first (``colonverify.threads``) and start fast."""


def __getattr__(name: str) -> Any:
    if name in _PUBLIC:
        value = getattr(importlib.import_module(_PUBLIC[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'colonverify' has no attribute {name!r}")


class _Package(types.ModuleType):
    """``colonverify.verify`` is the function, as it was with eager imports, though a subpackage has
    the same name: importing the subpackage binds it on its parent, which would shadow the function."""

    @property
    def verify(self) -> Any:
        return importlib.import_module("colonverify.verify").verify

    @verify.setter
    def verify(self, value: Any) -> None:  # the import system binding the subpackage: keep the function
        pass


sys.modules[__name__].__class__ = _Package


if TYPE_CHECKING:
    from colonverify.loaders import load_model, load_network
    from colonverify.network import Affine, Network
    from colonverify.properties import load_properties, load_property
    from colonverify.verify import Status, Verdict, VerifyOptions, verify


if "gymnasium" in sys.modules:  # register ColonNav-v0 now that it is free (else gymnasium.make imports it)
    importlib.import_module("colonverify.env")

__all__ = ["Affine", "Network", "Status", "Verdict", "VerifyOptions", "__version__", "load_model",
           "load_network", "load_properties", "load_property", "verify"]  # fmt: skip
