"""Every script in examples/ runs (the examples are tested documentation)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from colonverify.loaders import load_model

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_export_torch_policy_then_check(tmp_path):
    out = tmp_path / "demo.onnx"
    subprocess.run(
        [sys.executable, str(EXAMPLES / "export_torch_policy.py"), str(out)], check=True, timeout=120
    )
    model = load_model(out)
    assert model.network.describe() == "16-64-64-5"
    x = np.random.default_rng(0).uniform(0, 1, (10, 16))
    np.testing.assert_allclose(model.network.forward(x), model.runtime(x), atol=1e-5)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "colonverify",
            "check",
            str(out),
            "--method",
            "split",
            "--timeout",
            "2",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode in (0, 1, 3), proc.stderr
