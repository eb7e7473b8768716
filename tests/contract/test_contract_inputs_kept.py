"""A command never writes over its own inputs, and bad option values of the other commands are exit 2.

Found by fuzzing: ``eval M.onnx --csv M.onnx``, ``check M.onnx P.vnnlib --result-file P.vnnlib``,
``select POOL --csv POOL/M.json`` and ``repair M.onnx -o M.onnx`` replaced the model, property or sidecar
they read; ``sim render -o run.txt`` and negative ``--seed``s of ``eval``/``sim`` were internal errors
(exit 4); ``train --grid 5`` trained a policy before failing on the missing properties; ``repair`` of an
8x8 policy was an internal error.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from contract_helpers import ROOT, THETA_UP, assert_usage_error, cli, tiny_model


@pytest.fixture
def files(tmp_path: Path) -> tuple[Path, Path, Path]:
    model = tiny_model(tmp_path / "pool" / "M.onnx", seed=1)
    sidecar = model.with_suffix(".json")
    sidecar.write_text("{}\n")
    prop = Path(shutil.copy(THETA_UP, tmp_path / "P.vnnlib"))
    return model, sidecar, prop


@pytest.mark.parametrize(
    "args",
    [
        ["check", "{model}", "{prop}", "--result-file", "{prop}"],
        ["check", "{model}", "{prop}", "--result-file", "{model}"],
        ["eval", "{model}", "--csv", "{model}", "--episodes", "1"],
        ["eval", "{pool}", "--csv", "{sidecar}", "--episodes", "1"],
        ["select", "{pool}", "-p", "{prop}", "--csv", "{sidecar}", "--workers", "0"],
        ["repair", "{model}", "-o", "{model}"],
    ],
    ids=["check-prop", "check-model", "eval-model", "eval-sidecar", "select-sidecar", "repair"],
)
def test_an_output_onto_an_input_is_refused_and_the_input_kept(tmp_path, files, args):
    model, sidecar, prop = files
    names = {"model": model, "sidecar": sidecar, "prop": prop, "pool": model.parent}
    before = {p: p.read_bytes() for p in (model, sidecar, prop)}
    proc = cli([a.format(**names) for a in args], tmp_path / "home", tmp_path)
    assert_usage_error(proc, "is one of this command's inputs")
    assert {p: p.read_bytes() for p in before} == before


@pytest.mark.parametrize(
    "args, needle",
    [
        (["sim", "render", "-o", "run.txt"], "must end in .png"),
        (["sim", "run", "--seed", "-1"], "--seed"),
        (["eval", "{model}", "--seed", "-3"], "--seed"),
        (["sim", "bench", "--envs", "100000000", "--steps", "1"], "--envs"),
        (["train", "--grid", "5", "-o", "{tmp}/out", "--seeds", "0"], "--grid 5"),
        (["train", "--seeds", "99999999999999999999", "-o", "{tmp}/out"], "--seeds"),
        (
            ["repair", str(ROOT / "models" / "pool8" / "ppo" / "ppo_colon3_s000.onnx"), "-o", "{tmp}/r.onnx"],
            "4x4",
        ),
    ],
    ids=["render-suffix", "sim-seed", "eval-seed", "bench-envs", "train-grid", "train-seeds", "repair-8x8"],
)
def test_bad_values_of_the_other_commands_are_usage_errors(tmp_path, files, args, needle):
    model, _, _ = files
    proc = cli([a.format(model=model, tmp=tmp_path) for a in args], tmp_path / "home", tmp_path)
    assert_usage_error(proc, needle)
    assert not (tmp_path / "out").exists() and not (tmp_path / "r.onnx").exists()
