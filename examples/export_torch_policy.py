"""Save a PyTorch policy the usual way, ``torch.save(module)``: the file ``colonverify export`` takes.

This is how a policy trained elsewhere enters colonverify. Here it is a seeded, untrained 16-64-64-5
Linear/ReLU network; put your own trained module in its place (16 inputs: the 4x4 brightness grid,
5 outputs: the scores of center, up, down, right, left). Run from the repository root:

    python examples/export_torch_policy.py                 # writes out/policy.pt
    colonverify export out/policy.pt -o out/policy.onnx    # what module(x) computes, as ONNX
    colonverify check out/policy.onnx                      # the four colon properties
    colonverify check out/policy.onnx -p examples/my_prop.toml

``policy.pt`` is a pickle: what it computes lives in the Python code of its classes, not in the file, so
``colonverify check`` refuses it and names the fix, ``colonverify export``. The export loads the pickle
(``weights_only=False``: export only files you trust), runs ``module(x)`` in eval mode under
``torch.no_grad()`` through the TorchScript tracer, checks the written ONNX file against ``module(x)``
and writes it; that file is what is verified (and what to deploy). A ``state_dict`` goes the same way
with its activation stated, ``--activation relu``; a TorchScript file (``torch.jit.save``) is checked as
it is. From Python: ``colonverify.loaders.export.export_onnx("out/policy.pt", "out/policy.onnx")``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch


def make_policy(seed: int = 1) -> torch.nn.Module:
    """The stand-in for your trained policy: 16 inputs, two hidden ReLU layers of 64, 5 action scores."""
    torch.manual_seed(seed)
    return torch.nn.Sequential(
        torch.nn.Linear(16, 64),
        torch.nn.ReLU(),
        torch.nn.Linear(64, 64),
        torch.nn.ReLU(),
        torch.nn.Linear(64, 5),
    ).eval()


def main(out_dir: Path, seed: int = 1) -> Path:
    """Write ``out_dir/policy.pt`` (the pickled module); return its path."""
    policy = make_policy(seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    pt = out_dir / "policy.pt"
    torch.save(policy, pt)
    return pt


if __name__ == "__main__":
    print(f"wrote {main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path('out'))}")
