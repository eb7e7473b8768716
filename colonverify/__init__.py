"""colonverify: train, formally verify and select ReLU policies for safe autonomous colonoscopy navigation.

Public API::

    from colonverify import VerifyOptions, load_model, load_property, verify
    model = load_model("models/pool/lppo/lppo_colon3_s000.onnx")
    verdict = verify(model, load_property("properties/theta_up.vnnlib"), VerifyOptions(method="auto"))
    verdict.status, verdict.counterexample
"""

from __future__ import annotations

__version__ = "0.1.0"

from colonverify.loaders import load_model, load_network  # noqa: E402
from colonverify.network import Affine, Network  # noqa: E402
from colonverify.spec import load_properties, load_property  # noqa: E402
from colonverify.verify import Status, Verdict, VerifyOptions, verify  # noqa: E402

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
