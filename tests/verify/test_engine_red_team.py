"""What a red-team pass of the engines found (no wrong verdict; answers missed or misstated): relu-split's
rounding bound overwritten by the region index (an easy proof of a second region came out unknown, every
relu-split holds reported a rounding bound of 0), ``auto`` giving up where input splitting proves, and a
violation rate added up over overlapping regions."""

from __future__ import annotations

import numpy as np

from colonverify.loaders import load_model
from colonverify.loaders.onnx import save_onnx
from colonverify.network import Affine, Network
from colonverify.properties import load_property
from colonverify.verify import VerifyOptions, verify

VNNLIB = """(declare-const X_0 Real)(declare-const X_1 Real)(declare-const Y_0 Real)(declare-const Y_1 Real)
(assert (or (and (>= X_0 0) (<= X_0 0.1)) (and (>= X_0 0.9) (<= X_0 1))))
(assert (>= X_1 0))(assert (<= X_1 1))(assert (>= Y_0 0.3))(assert (<= Y_0 0.7))
"""


def test_every_region_is_proved_and_the_rounding_bound_is_the_box_s(tmp_path):
    eye = Affine(np.eye(2), np.zeros(2))
    save_onnx(Network((eye, eye)), tmp_path / "id.onnx")
    (tmp_path / "gap.vnnlib").write_text(VNNLIB)
    model, prop = load_model(tmp_path / "id.onnx"), load_property(tmp_path / "gap.vnnlib")
    verdicts = {m: verify(model, prop, VerifyOptions(method=m, timeout=30)) for m in ("relu-split", "milp")}
    assert all(v.status.value == "unsat" for v in verdicts.values()), {
        m: v.reason for m, v in verdicts.items()
    }
    assert 0 < verdicts["relu-split"].rounding_bound < 1e-5


def test_auto_tries_input_splitting_where_the_whole_box_rounding_blocks_the_others(tmp_path):
    """relu-split and the MILP stop at once here, the whole box's float32 rounding bound (0.65) being larger
    than the margin (0.32); input splitting bounds the rounding per box and proves it (a fuzzed net)."""
    net = Network(
        (
            Affine(np.array([[-0.5787926316261292], [-876.897216796875], [-23084.732421875]]),
                   np.array([1.6833966970443726, 1.5606858730316162, 27.392906188964844])),
            Affine(np.array([[1.3221553564071655, -1153.0419921875, 26.073013305664062],
                             [2.952147960662842, 0.053196825087070465, 0.009504368528723717]]),
                   np.array([-791.6695556640625, -0.8945649266242981])),
        )
    )  # fmt: skip
    save_onnx(net, tmp_path / "m.onnx")
    (tmp_path / "p.vnnlib").write_text(
        "(declare-const X_0 Real)(declare-const Y_0 Real)(declare-const Y_1 Real)\n"
        "(assert (>= X_0 -0.780477479842745))(assert (<= X_0 0.21952252015725504))\n"
        "(assert (>= (- Y_0 Y_1) -792.9905396907501))\n"
    )
    model, prop = load_model(tmp_path / "m.onnx"), load_property(tmp_path / "p.vnnlib")
    assert verify(model, prop, VerifyOptions(method="relu-split", timeout=15)).status.value == "unknown"
    v = verify(model, prop, VerifyOptions(timeout=15))
    assert v.status.value == "unsat", v.reason


def test_no_violation_rate_is_claimed_for_overlapping_regions(tmp_path):
    """Region A's unsafe set is never met, region B (inside A) always: adding the regions' shares up gave
    "violated 0.50, holds 0.50" as exact bounds, where 0.999 of the precondition violates."""
    import pytest

    from colonverify.verify.count import CountOptions, RateUndefined, measure_rate

    eye = Affine(np.eye(2), np.zeros(2))
    save_onnx(Network((eye, eye)), tmp_path / "id.onnx")
    (tmp_path / "p.vnnlib").write_text(
        "(declare-const X_0 Real)(declare-const X_1 Real)(declare-const Y_0 Real)(declare-const Y_1 Real)\n"
        "(assert (or (and (>= X_0 0) (<= X_0 1) (>= X_1 0) (<= X_1 1) (>= Y_0 5))"
        " (and (>= X_0 0) (<= X_0 1) (>= X_1 0) (<= X_1 0.999) (>= Y_1 -1))))\n"
    )
    model, prop = load_model(tmp_path / "id.onnx"), load_property(tmp_path / "p.vnnlib")
    v = verify(model, prop, VerifyOptions(timeout=15))
    assert v.status.value == "sat"
    with pytest.raises(RateUndefined, match="overlap"):
        measure_rate(model, prop, v.status, CountOptions(timeout=5))
