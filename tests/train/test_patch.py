"""Local patches: exact outside the band, proved inside, any depth, through ONNX and the repair command."""

from __future__ import annotations

import json

import numpy as np
import onnxruntime as ort
import pytest
from nets import random_network
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.loaders.onnx import save_onnx
from colonverify.network import Affine, Network
from colonverify.properties import load_properties
from colonverify.train.patch import apply_patches, plan_patches, support
from colonverify.verify import VerifyOptions, verify

PROPS = {p.name: p for _, p in load_properties(None)}


def _unsafe(net: Network, action: int) -> Network:
    """``net`` with the score of ``action`` raised by 10 everywhere (it then violates its property)."""
    last = net.layers[-1]
    return Network((*net.layers[:-1], Affine(last.W, last.b + np.eye(5)[action] * 10)))


def _far_from(box_lo: np.ndarray, box_hi: np.ndarray, X: np.ndarray, band: float) -> np.ndarray:
    d = np.maximum(box_lo - X, 0).sum(1) + np.maximum(X - box_hi, 0).sum(1)
    return d >= band


@pytest.mark.parametrize("sizes", [[16, 5], [16, 12, 5], [16, 12, 10, 5], [16, 8, 8, 8, 5]])
def test_patched_network_is_the_original_outside_the_band_and_proved_inside(sizes):
    rng = np.random.default_rng(len(sizes))
    prop = PROPS["theta_up"]
    net = _unsafe(random_network(rng, sizes), 1)
    assert verify(net, prop, VerifyOptions(method="milp")).status.value == "sat"
    patches = plan_patches(net, [prop])
    band = 0.05
    patched = apply_patches(net, patches, band)
    X = rng.uniform(0, 1, (4000, 16))
    box = prop.regions[0].box
    far = _far_from(box.lo, box.hi, X, band)
    assert far.sum() > 1000
    np.testing.assert_allclose(patched.forward(X[far]), net.forward(X[far]), rtol=0, atol=1e-9)
    # everywhere: the difference is the support times the shift (the patch computes what it says)
    diff = patched.forward(X) - net.forward(X)
    np.testing.assert_allclose(diff, support(X, box, band)[:, None] * patches[0].shift[None, :], atol=1e-9)
    for method in ("milp", "split"):  # both engines prove the patched network
        assert verify(patched, prop, VerifyOptions(method=method, timeout=60)).status.value == "unsat"


def test_forbidden_action_patch_only_lowers_the_forbidden_score():
    rng = np.random.default_rng(5)
    net = _unsafe(random_network(rng, [16, 10, 10, 5]), 2)
    (patch,) = plan_patches(net, [PROPS["theta_down"]])
    assert patch.shift[2] < 0 and np.count_nonzero(patch.shift) == 1


def test_safe_properties_need_no_patch_and_the_network_is_unchanged():
    b = np.zeros(5)
    b[0] = 1.0  # always "center": every Theta holds
    net = Network((Affine(np.zeros((4, 16)), np.zeros(4)), Affine(np.zeros((5, 4)), b)))
    assert plan_patches(net, list(PROPS.values())) == []
    assert apply_patches(net, []) is net


def test_patched_onnx_matches_onnxruntime(tmp_path):
    rng = np.random.default_rng(7)
    net = _unsafe(random_network(rng, [16, 12, 12, 5]), 4)
    patched = apply_patches(net, plan_patches(net, [PROPS["theta_left"], PROPS["theta_up"]]))
    save_onnx(patched, tmp_path / "p.onnx")
    sess = ort.InferenceSession(str(tmp_path / "p.onnx"))
    X = rng.uniform(0, 1, (512, 16)).astype(np.float32)
    got = sess.run(None, {sess.get_inputs()[0].name: X})[0]
    np.testing.assert_allclose(got, patched.forward(X.astype(np.float64)), atol=1e-4)


def test_repair_command_patches_an_unsafe_onnx_and_keeps_every_far_action(tmp_path):
    rng = np.random.default_rng(11)
    net = _unsafe(random_network(rng, [16, 16, 16, 5]), 3)
    src = tmp_path / "unsafe.onnx"
    save_onnx(net, src)
    out = tmp_path / "fixed.onnx"
    res = CliRunner().invoke(
        app, ["repair", str(src), "-o", str(out), "--episodes", "2", "--json", "--timeout", "20"]
    )
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["verified"] and doc["method"] == "patch" and doc["patches"] >= 1
    assert json.loads(out.with_suffix(".json").read_text())["verified"]
    res = CliRunner().invoke(app, ["check", str(out), "--method", "milp"])  # the written file, by MILP
    assert res.exit_code == 0, res.output
    assert doc["agreement"] >= 0.9


def test_an_interrupted_repair_leaves_the_previous_output_and_its_sidecar(tmp_path, monkeypatch):
    """Candidates are checked in a hidden file: Ctrl-C during the run must not put an unverified candidate
    under a sidecar that says ``verified`` (it did: the candidates were written onto ``--output``)."""
    import colonverify.train.repair as repair

    rng = np.random.default_rng(11)
    src = tmp_path / "unsafe.onnx"
    save_onnx(_unsafe(random_network(rng, [16, 16, 16, 5]), 3), src)
    out = tmp_path / "fixed.onnx"
    out.write_bytes(b"the verified policy of an earlier run")
    out.with_suffix(".json").write_text('{"verified": true}\n')
    calls = []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:  # the first candidate has been written and is being checked
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    real = repair.exact_certificate
    monkeypatch.setattr(repair, "exact_certificate", interrupted)
    with pytest.raises(KeyboardInterrupt):
        repair.repair_model(src, out, [p for _, p in load_properties(None)], episodes=2, check_timeout=20)
    assert out.read_bytes() == b"the verified policy of an earlier run"
    assert out.with_suffix(".json").read_text() == '{"verified": true}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fixed.json", "fixed.onnx", "unsafe.onnx"]


def test_train_certify_falls_back_to_a_patch_when_repair_rounds_do_not_prove(tmp_path):
    from colonverify.loaders import load_model
    from colonverify.train.certificate import certified, exact_certificate
    from colonverify.train.certify import _patch_exported

    props = list(PROPS.values())
    b = np.zeros(5)
    b[2] = 1.0  # always "down": theta_down violated
    path = tmp_path / "p.onnx"
    save_onnx(Network((Affine(np.zeros((4, 16)), np.zeros(4)), Affine(np.zeros((5, 4)), b))), path)
    cert = exact_certificate(load_model(path), props, 10)
    assert not certified(cert)
    new_cert, patched = _patch_exported(path, props, cert, 10)
    assert patched and certified(new_cert)
    for p in props:  # the file on disk is the proved one
        assert verify(load_model(path), p, VerifyOptions(method="milp")).status.value == "unsat"


@pytest.mark.slow
@pytest.mark.parametrize("args", [["--strategy", "bogus"], ["--band", "nan"]])
def test_repair_bad_method_or_band_is_one_line_exit_2(tmp_path, args):
    import subprocess
    import sys

    out = tmp_path / "r.onnx"
    cmd = [
        sys.executable,
        "-m",
        "colonverify",
        "repair",
        "models/pool/lppo/lppo_colon3_s000.onnx",
        "-o",
        str(out),
    ]
    res = subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and not out.exists()
    assert len(res.stderr.strip().splitlines()) == 1 and res.stderr.startswith("error:"), res.stderr
