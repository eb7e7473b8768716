"""``--grid``: training and simulating on an n x n observation, and the default properties chosen by a
model's input size in ``check`` and ``select`` (16: the 4x4 ones, 64: ``properties/grid8/``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from inprocess import run_main
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.loaders import load_model
from colonverify.loaders.onnx import save_onnx
from colonverify.network import Affine, Network

runner = CliRunner()


def _centre_model(path: Path, n_inputs: int) -> Path:
    """Always picks 'center' by a wide margin: every colon property holds."""
    rng = np.random.default_rng(0)
    net = Network(
        (
            Affine(rng.normal(0, 0.1, (8, n_inputs)), np.zeros(8)),
            Affine(rng.normal(0, 0.1, (5, 8)), [5.0, 0, 0, 0, 0]),
        )
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    save_onnx(net, path)
    return path


def _property_files(doc: dict) -> list[str]:
    return [r["path"] for r in doc["results"]]


def test_check_of_a_64_input_model_uses_the_grid8_properties(tmp_path):
    model = _centre_model(tmp_path / "m64.onnx", 64)
    result = runner.invoke(app, ["check", str(model), "--json"])
    assert result.exit_code == 0, result.output
    paths = _property_files(json.loads(result.stdout))
    assert [Path(p).name for p in paths] == [f"theta_{s}.vnnlib" for s in ("up", "down", "left", "right")]
    assert all(Path(p).parent.name == "grid8" for p in paths)


def test_check_of_a_16_input_model_still_uses_the_4x4_properties(tmp_path):
    result = runner.invoke(app, ["check", str(_centre_model(tmp_path / "m16.onnx", 16)), "--json"])
    assert result.exit_code == 0, result.output
    assert all(Path(p).parent.name == "properties" for p in _property_files(json.loads(result.stdout)))


def test_a_model_of_no_shipped_grid_needs_p(tmp_path):
    model = _centre_model(tmp_path / "m36.onnx", 36)
    proc = run_main(["check", str(model)])
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [
        f"error: {model}: the network has 36 inputs, and the shipped colon properties are for 16 (4x4) or "
        "64 (8x8) inputs: give the properties to check with -p"
    ]


def test_select_of_an_8x8_pool_uses_the_grid8_properties(tmp_path):
    pool = tmp_path / "pool"
    for seed in (0, 1):
        _centre_model(pool / f"ppo_colon3_s00{seed}.onnx", 64)
    result = runner.invoke(app, ["select", str(pool), "--json", "--workers", "0"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["table"]["pool"]["safe"] == 2
    for model in doc["models"]:
        assert {Path(r["path"]).parent.name for r in model["results"]} == {"grid8"}


def test_select_of_a_pool_mixing_grids_selects_the_main_grid_and_names_the_others(tmp_path):
    """``models/`` holds 4x4 (``pool/``) and 8x8 (``pool8/``) policies: without -p each grid needs its own
    properties, so the grid most policies use is selected, one warning naming the command for the rest."""
    pool = tmp_path / "pool"
    for name, grid in (("a", 4), ("b", 4), ("wide/c", 8)):
        _centre_model(pool / f"{name}.onnx", grid * grid)
        (pool / f"{name}.json").write_text(json.dumps({"algo": "ppo", "config": {"grid": grid}}))
    result = runner.invoke(app, ["select", str(pool), "--workers", "0", "--json"])
    assert result.exit_code in (0, 1), result.output
    doc = json.loads(result.stdout)
    assert sorted(Path(m["path"]).name for m in doc["models"]) == ["a.onnx", "b.onnx"]
    assert "1 policies of 8x8 observations are not selected here" in result.stderr
    assert f"colonverify select {(pool / 'wide').as_posix()}" in " ".join(result.stderr.split())


@pytest.mark.slow  # verifies the 24 shipped policies (seconds); the rule is the mixing-grids test's above
def test_select_of_the_shipped_models_folder_runs_the_4x4_pool(tmp_path):
    result = runner.invoke(app, ["select", "models/", "--json", "--store", str(tmp_path / "s.db")])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert len(doc["models"]) == 24 and "models/pool8" in result.stderr


@pytest.mark.slow
def test_sim_run_on_the_8x8_grid(tmp_path):
    result = runner.invoke(
        app, ["sim", "run", "--grid", "8", "--colon", "colon0", "--episodes", "2", "--json"]
    )
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert (
        doc["grid"] == 8
        and doc["success_rate"] == 1.0
        and set(doc["runtime"])
        == {
            "theta_up",
            "theta_down",
            "theta_left",
            "theta_right",
        }
    )
    model = _centre_model(tmp_path / "m64.onnx", 64)
    result = runner.invoke(app, ["sim", "run", str(model), "--colon", "colon0", "--episodes", "1", "--json"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["grid"] == 8  # the model's own grid
    result = runner.invoke(app, ["sim", "run", str(model), "--grid", "4", "--episodes", "1"])
    assert result.exit_code == 2 and "--grid 4: the policy reads a 8x8 observation" in result.output


def test_train_certify_on_a_grid_without_shipped_properties_fails_first(tmp_path):
    result = runner.invoke(app, ["train", "--grid", "6", "--certify", "-o", str(tmp_path / "p")])
    assert result.exit_code == 2 and "--grid 6: the network has 36 inputs" in result.output
    assert not list((tmp_path / "p").glob("*.onnx"))


@pytest.mark.slow
def test_train_grid_8_end_to_end(tmp_path):
    """A tiny 8x8 run: a 64-input policy whose sidecar records the grid and whose check uses grid8."""
    out = tmp_path / "pool8"
    args = ["train", "--grid", "8", "--algo", "ppo", "--seeds", "0", "--total-timesteps", "4096"]
    result = runner.invoke(app, [*args, "--eval-episodes", "2", "-o", str(out), "--no-progress"])
    assert result.exit_code == 0, result.output
    model = out / "ppo_colon3_s000.onnx"
    assert load_model(model).network.input_dim == 64
    side = json.loads((out / "ppo_colon3_s000.json").read_text())
    assert side["config"]["grid"] == 8 and side["env_steps"] == 4096
    result = runner.invoke(app, ["check", str(model), "--json", "--timeout", "2"])
    assert result.exit_code in (0, 1, 3), result.output
    assert {Path(p).parent.name for p in _property_files(json.loads(result.stdout))} == {"grid8"}
