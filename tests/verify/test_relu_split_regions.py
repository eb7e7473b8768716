"""relu-split on a property of several input regions, in the deployed arithmetic (a red-team pass found the
rounding bound overwritten by the region index: an easy proof of the second region came out unknown, and
every relu-split holds reported a rounding bound of 0)."""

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
