"""colonverify: train, formally verify and select ReLU policies for safe autonomous colonoscopy navigation.

Public API::

    from colonverify import load_model, load_property, verify, VerifyOptions
    model = load_model("models/pool/lppo/lppo_colon3_s000.onnx")
    verdict = verify(model, load_property("properties/theta_up.vnnlib"), VerifyOptions(method="auto"))
    verdict.status, verdict.counterexample

Names are imported on first use, so ``import colonverify.cli`` (and ``colonverify --help``) stays fast.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "Affine": "colonverify.network",
    "Network": "colonverify.network",
    "load_model": "colonverify.loaders",
    "load_network": "colonverify.loaders",
    "load_properties": "colonverify.spec",
    "load_property": "colonverify.spec",
    "Status": "colonverify.verify",
    "Verdict": "colonverify.verify",
    "VerifyOptions": "colonverify.verify",
    "verify": "colonverify.verify",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'colonverify' has no attribute {name!r}")
