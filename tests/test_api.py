"""The public Python API: the names the README shows are importable and work end to end."""

from __future__ import annotations

from pathlib import Path

from colonverify import Status, VerifyOptions, load_model, load_property, verify

ROOT = Path(__file__).resolve().parents[1]


def test_readme_snippet_runs():
    import colonverify.verify.split  # noqa: F401  (importing submodules must not shadow the function)

    assert callable(colonverify.verify) and verify is colonverify.verify
    model = load_model(ROOT / "models" / "pool" / "lppo" / "lppo_colon3_s000.onnx")
    v = verify(model, load_property(ROOT / "properties" / "theta_down.vnnlib"), VerifyOptions(timeout=30))
    assert v.status is Status.SAT and v.counterexample is not None and v.margin >= 0
    assert colonverify.__version__
