"""A user's second day (issue 26): messages that name the right file and say what happened.

- a model that does not fit the shipped default properties is the model's problem, not a file inside
  the package's;
- ``repair`` of a policy that is already safe says so (not "verified by patch after 1 rounds");
- a timeout says how much was searched and the best bound reached, not only "time limit reached";
- ``sim run lumnen`` suggests ``lumen``;
- ``check --no-progress`` hides its progress bars, as ``select --no-progress`` does.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.loaders.onnx import save_onnx
from colonverify.network import Affine, Network

runner = CliRunner()
CERT = "models/pool/lppo_cert/lppo_colon3_s000.onnx"  # proved safe, but not in a few milliseconds


def _net(n_in: int, n_out: int, bias: np.ndarray | None = None) -> Network:
    return Network(
        (
            Affine(np.zeros((4, n_in)), np.zeros(4)),
            Affine(np.zeros((n_out, 4)), np.zeros(n_out) if bias is None else bias),
        )
    )


@pytest.fixture
def three_outputs(tmp_path):
    path = tmp_path / "m.onnx"
    save_onnx(_net(16, 3), path)
    return path


# ---------------------------------------------------------------- 5: the model, not the package's file


def test_check_blames_the_model_not_the_shipped_default_property(three_outputs):
    res = runner.invoke(app, ["check", str(three_outputs)])
    assert res.exit_code == 2 and res.stdout == ""
    assert res.stderr.splitlines() == [
        f"error: {three_outputs}: the model has 3 outputs, but the default colon properties need 16 inputs "
        "(4x4 observation) and 5 outputs (5 action scores); give -p PROPERTY for another network"
    ]


def test_select_blames_the_model_not_the_shipped_default_property(three_outputs, tmp_path):
    res = runner.invoke(
        app, ["select", str(three_outputs), "--workers", "0", "--store", str(tmp_path / "s.db")]
    )
    assert res.exit_code == 2
    (line,) = res.stderr.splitlines()
    assert "colonverify/data" not in line and "property declares" not in line
    assert f"{three_outputs}: the model has 3 outputs, but the default colon properties need" in line


def test_a_property_the_user_gave_is_named_with_the_model(three_outputs):
    res = runner.invoke(app, ["check", str(three_outputs), "properties/theta_up.vnnlib"])
    assert res.exit_code == 2
    assert res.stderr.splitlines() == [
        f"error: properties/theta_up.vnnlib: property declares 16 inputs and 5 outputs, but the network "
        f"{three_outputs} has 16 inputs and 3 outputs"
    ]


def test_check_proof_names_the_property_file_it_was_given(three_outputs, tmp_path):
    cert = tmp_path / "c.cert.npz"
    res = runner.invoke(app, ["check", CERT, "properties/theta_left.vnnlib", "--certificate", str(tmp_path)])
    assert res.exit_code == 0, res.output
    (tmp_path / "theta_left.cert.npz").rename(cert)
    res = runner.invoke(app, ["check-proof", str(cert), str(three_outputs), "properties/theta_left.vnnlib"])
    assert res.exit_code == 2
    assert res.stderr.startswith("error: properties/theta_left.vnnlib: property declares")


# ---------------------------------------------------------------- 9a: repair of a safe policy


def test_repair_of_an_already_safe_policy_says_so_and_changes_nothing(tmp_path):
    bias = np.zeros(5)
    bias[0] = 1.0  # always "center": every colon property holds
    src, out = tmp_path / "safe.onnx", tmp_path / "out.onnx"
    save_onnx(_net(16, 5, bias), src)
    res = runner.invoke(app, ["repair", str(src), "-o", str(out), "--episodes", "1"])
    assert res.exit_code == 0, res.output
    assert "already safe, unchanged" in res.stdout
    assert "by patch" not in res.stdout and "rounds" not in res.stdout
    doc = json.loads(out.with_suffix(".json").read_text())
    assert doc["verified"] and doc["already_safe"] and doc["method"] == "unchanged"
    assert doc["rounds"] == 0 and doc["patches"] == 0


@pytest.mark.parametrize(("rounds", "said"), [(1, "after 1 round,"), (3, "after 3 rounds,")])
def test_repair_counts_its_rounds_in_english(tmp_path, monkeypatch, rounds, said):
    import colonverify.train.repair as repair

    metrics = {"success_rate": 1.0, "mean_contacts": 0.0}
    doc = {
        "output": "out.onnx", "verified": True, "already_safe": False, "method": "patch", "rounds": rounds,
        "agreement": 1.0, "agreement_states": 10, "before": metrics, "after": metrics, "time_s": 0.1,
    }  # fmt: skip
    monkeypatch.setattr(repair, "repair_model", lambda *a, **k: doc)
    res = runner.invoke(app, ["repair", CERT, "-o", str(tmp_path / "out.onnx")])
    assert res.exit_code == 0, res.output
    assert f"verified by patch {said} 0 patches in 0.1 s" in res.stdout and "wrote out.onnx" in res.stdout


# ---------------------------------------------------------------- 9b: what a timeout did


def _reasons(method: str, timeout: str) -> list[dict]:
    res = runner.invoke(
        app, ["check", CERT, "properties/theta_up.vnnlib", "--method", method, "--timeout", timeout, "--json"]
    )
    assert res.exit_code == 3, res.output
    return json.loads(res.stdout)["results"]


def test_a_split_timeout_says_how_many_boxes_and_the_best_bound():
    (r,) = _reasons("split", "0.001")
    said = r"time limit reached after [\d,]+ box(es)? searched; best bound: margin <= (\S+)"
    m = re.fullmatch(said + r" \(needs < 0 to prove\)", r["reason"])
    assert m, r["reason"]
    assert float(m.group(2)) <= r["margin_upper"] * (1 + 1e-3) + 1e-9  # no looser than the verdict's bound


def test_a_relu_split_timeout_says_how_many_domains_and_the_best_bound():
    (r,) = _reasons("relu-split", "0.05")  # the proof needs ~1000 domains: 0.2 s or more
    assert re.fullmatch(
        r"time limit reached after [\d,]+ domains? searched; "
        r"(best bound: margin <= \S+ \(needs < 0 to prove\)|no proved bound on the margin yet)",
        r["reason"],
    ), r["reason"]


# ---------------------------------------------------------------- 9c: a typo of a built-in policy


@pytest.mark.parametrize(
    ("args", "name", "guess"),
    [(["sim", "run", "lumnen"], "lumnen", "lumen"), (["sim", "render", "randm"], "randm", "random")],
)
def test_sim_suggests_the_builtin_policy_a_typo_is_close_to(args, name, guess):
    res = runner.invoke(app, args)
    assert res.exit_code == 2
    assert res.stderr.splitlines() == [f"error: {name}: no such model file; did you mean '{guess}'?"]


def test_sim_suggests_nothing_for_a_missing_model_file():
    res = runner.invoke(app, ["sim", "run", "missing.onnx"])
    assert res.exit_code == 2
    assert res.stderr.splitlines() == ["error: missing.onnx: no such model file"]


# ---------------------------------------------------------------- 9d: check --no-progress


def test_check_no_progress_hides_the_bars_on_a_terminal():
    tty = {"TTY_COMPATIBLE": "1", "TTY_INTERACTIVE": "1", "COLUMNS": "120"}  # Rich: stderr is a terminal
    unsafe = "models/pool/lppo/lppo_colon3_s000.onnx"  # four counterexamples in milliseconds
    shown = runner.invoke(app, ["check", unsafe], env=tty)
    assert "verifying" in shown.stderr  # the bar, without the option
    quiet = runner.invoke(app, ["check", unsafe, "--no-progress"], env=tty)
    assert quiet.exit_code == shown.exit_code == 1, quiet.output
    assert quiet.stderr == ""
    assert re.search(
        r"--no-progress\s+No progress bar on stderr\.", runner.invoke(app, ["check", "--help"]).stdout
    )
