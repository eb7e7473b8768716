"""colonverify: train, formally verify and select ReLU policies for safe autonomous colonoscopy navigation.

Public API::

    from colonverify import load_model, load_property, verify, VerifyOptions
    model = load_model("models/policy.onnx")
    verdict = verify(model, load_property("properties/theta_up.vnnlib"), VerifyOptions(method="auto"))
    verdict.status, verdict.counterexample
"""

from __future__ import annotations

__version__ = "0.1.0"

from colonverify.loaders import load_model, load_network
from colonverify.network import Affine, Network
from colonverify.spec import load_properties, load_property
from colonverify.verify import Status, Verdict, VerifyOptions, verify

__all__ = [
    "Affine",
    "Network",
    "Status",
    "Verdict",
    "VerifyOptions",
    "__version__",
    "load_model",
    "load_network",
    "load_properties",
    "load_property",
    "verify",
]
