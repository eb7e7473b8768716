"""Every script and file in examples/ works as the README uses it (the examples are tested documentation)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from colonverify.loaders import load_model
from colonverify.properties import default_property_paths, load_property

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _colonverify(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "colonverify", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=cwd,
        env=env,
    )


@pytest.mark.slow  # ~10-20 s: torch export and two property proofs in subprocesses
def test_export_torch_policy_writes_the_file_the_readme_exports_and_checks(tmp_path):
    """``python examples/export_torch_policy.py``, ``colonverify export out/policy.pt -o out/policy.onnx``,
    then ``colonverify check out/policy.onnx ...`` there (``check out/policy.pt`` names the export)."""
    (tmp_path / "examples").mkdir()
    (tmp_path / "examples" / "my_prop.toml").write_bytes((EXAMPLES / "my_prop.toml").read_bytes())
    made = subprocess.run(
        [sys.executable, str(EXAMPLES / "export_torch_policy.py")],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert made.returncode == 0, made.stderr
    assert made.stdout.split() == ["wrote", "out/policy.pt"]
    refused = _colonverify("check", "out/policy.pt", cwd=tmp_path)
    assert refused.returncode == 2 and refused.stdout == ""
    assert refused.stderr.strip().endswith("colonverify export out/policy.pt -o out/policy.onnx")
    exported = _colonverify("export", "out/policy.pt", "-o", "out/policy.onnx", cwd=tmp_path)
    assert exported.returncode == 0, exported.stderr
    onnx = load_model(tmp_path / "out" / "policy.onnx")
    assert onnx.network.describe() == "16-64-64-5"
    sys.path.insert(0, str(EXAMPLES))
    try:
        from export_torch_policy import make_policy
    finally:
        sys.path.remove(str(EXAMPLES))
    import torch

    x = np.random.default_rng(0).uniform(0, 1, (10, 16))
    with torch.no_grad():
        expected = make_policy()(torch.tensor(x, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(onnx.network.forward(x), expected, atol=1e-5)
    theta_up = str(default_property_paths()[0])
    checked = _colonverify(
        "check", "out/policy.onnx", "-p", theta_up, "-p", "examples/my_prop.toml", "--json", cwd=tmp_path
    )
    assert checked.returncode == 0, checked.stdout + checked.stderr  # both hold for this policy
    doc = json.loads(checked.stdout)
    assert doc["model"] == "out/policy.onnx"
    assert [(r["property"], r["status"]) for r in doc["results"]] == [
        ("theta_up", "unsat"),
        ("centre_bright", "unsat"),
    ]


def test_my_prop_toml_is_a_fifth_property_never_go_center_when_the_centre_is_bright():
    prop = load_property(EXAMPLES / "my_prop.toml")
    shipped = [load_property(p) for p in default_property_paths()]
    (region,) = prop.regions
    assert prop.name == "centre_bright" and prop.name not in {p.name for p in shipped}
    centre = [5, 6, 9, 10]
    assert np.all(region.box.lo[centre] == 0.8) and np.all(region.box.hi[centre] == 1.0)
    others = [i for i in range(16) if i not in centre]
    assert np.all(region.box.lo[others] == 0.0) and np.all(region.box.hi[others] == 0.6)
    x = (region.box.lo + region.box.hi) / 2
    goes_center, goes_up = [3.0, 0, 0, 0, 0], [0, 3.0, 0, 0, 0]
    assert prop.margin(x, goes_center) >= 0 > prop.margin(x, goes_up)  # only center is forbidden
