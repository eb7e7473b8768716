"""Export a (seeded, untrained) 16-64-64-5 torch policy to ONNX and check it with colonverify.

This is how a policy trained elsewhere enters colonverify: any ONNX export of a Linear/ReLU network
with 16 inputs and 5 outputs works. Run:

    python examples/export_torch_policy.py out/demo_policy.onnx
    colonverify check out/demo_policy.onnx
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import torch


def main(out: Path, seed: int = 0) -> Path:
    """Write the policy to ``out`` and return the path."""
    torch.manual_seed(seed)
    policy = torch.nn.Sequential(
        torch.nn.Linear(16, 64),
        torch.nn.ReLU(),
        torch.nn.Linear(64, 64),
        torch.nn.ReLU(),
        torch.nn.Linear(64, 5),
    ).eval()
    out.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter is deprecated but needs no extra package
        torch.onnx.export(
            policy,
            torch.zeros(1, 16),
            str(out),
            dynamo=False,
            input_names=["obs"],
            output_names=["scores"],
            dynamic_axes={"obs": {0: "N"}, "scores": {0: "N"}},
        )
    return out


if __name__ == "__main__":
    print(main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("out/demo_policy.onnx")))
