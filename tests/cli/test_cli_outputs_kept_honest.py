"""Outputs that could be read as about another model or property (found by a red-team pass): a stale
certificate left in ``--certificate DIR``, two properties of one name, a repair that replaces its input's
training sidecar, and folders made for a run refused on bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

from typer.testing import CliRunner

from colonverify.cli import app

runner = CliRunner()
SAFE = Path("models/pool/lppo_cert/lppo_colon3_s000.onnx")  # every property holds
UNSAFE = Path("models/pool/lppo/lppo_colon3_s000.onnx")  # theta_down is violated


def test_a_certificate_folder_keeps_no_proof_of_an_earlier_model(tmp_path):
    certs = tmp_path / "certs"
    prop = ["-p", "properties/theta_down.vnnlib", "--timeout", "60", "--no-progress"]
    assert runner.invoke(app, ["check", str(SAFE), *prop, "--certificate", str(certs)]).exit_code == 0
    assert (certs / "theta_down.cert.npz").is_file()
    assert runner.invoke(app, ["check", str(UNSAFE), *prop, "--certificate", str(certs)]).exit_code == 1
    assert not (certs / "theta_down.cert.npz").exists()  # it proved the first model, not this one


def test_two_properties_of_one_name_are_refused_before_any_work(tmp_path):
    for d, lo in (("a", "0.8"), ("b", "0.7")):
        (tmp_path / d).mkdir()
        text = Path("properties/theta_up.vnnlib").read_text()
        (tmp_path / d / "theta_up.vnnlib").write_text(text.replace("0.8", lo))
    args = ["-p", str(tmp_path / "a" / "theta_up.vnnlib"), "-p", str(tmp_path / "b" / "theta_up.vnnlib")]
    for command in (["check", str(SAFE)], ["select", str(SAFE.parent)]):
        result = runner.invoke(app, [*command, *args, "--no-progress"])
        assert result.exit_code == 2, result.output
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and "has the name of another property" in lines[0]


def test_repair_does_not_replace_its_input_s_sidecar(tmp_path):
    shutil.copy(UNSAFE, tmp_path / "m.onnx")
    shutil.copy(UNSAFE.with_suffix(".json"), tmp_path / "m.json")
    before = (tmp_path / "m.json").read_bytes()
    result = runner.invoke(app, ["repair", str(tmp_path / "m.onnx"), "-o", str(tmp_path / "m.ONNX")])
    assert result.exit_code == 2 and "the sidecar of the input" in result.stderr
    assert (tmp_path / "m.json").read_bytes() == before and not (tmp_path / "m.ONNX").exists()


def test_a_repair_refused_on_bad_input_makes_no_folders(tmp_path):
    result = runner.invoke(
        app, ["repair", str(tmp_path / "nope.onnx"), "-o", str(tmp_path / "new" / "x" / "r.onnx")]
    )
    assert result.exit_code == 2 and "no such model file" in result.stderr
    assert not (tmp_path / "new").exists()
