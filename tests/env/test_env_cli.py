"""``colonverify sim`` through the real CLI app."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from colonverify.cli import app

runner = CliRunner()


def test_sim_run_json_keys():
    result = runner.invoke(app, ["sim", "run", "lumen", "--colon", "colon0", "--episodes", "3", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert {"success_rate", "mean_steps", "mean_contacts", "normalized_distance", "mean_path_ratio"} <= set(
        data
    )
    assert data["episodes"] == 3 and data["success_rate"] == 1.0 and data["policy"] == "lumen"


def test_sim_run_bad_colon_is_one_line_exit_2():
    result = runner.invoke(app, ["sim", "run", "--colon", "colon9", "--json"])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: unknown colon 'colon9'")
    assert result.stdout == ""


def test_sim_run_bad_model_is_exit_2(tmp_path):
    bad = tmp_path / "policy.onnx"
    bad.write_bytes(b"not an onnx file")
    result = runner.invoke(app, ["sim", "run", str(bad), "--colon", "colon0"])
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and str(bad) in result.stderr


def test_sim_bench_json():
    result = runner.invoke(app, ["sim", "bench", "--envs", "8", "--steps", "20", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["steps_per_s"] > 0 and data["envs"] == 8


@pytest.mark.slow
def test_sim_render_writes_png(tmp_path):
    out = tmp_path / "run.png"
    result = runner.invoke(
        app, ["sim", "render", "lumen", "--colon", "colon0", "-o", str(out), "--frames", "2"]
    )
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert re.search(r"^contacts +\d+$", result.stdout, re.M)
    assert re.search(r"^success +True$", result.stdout, re.M)
    assert re.search(r"^normalised distance +1\.000$", result.stdout, re.M) and "path ratio " in result.stdout
    assert "progress" not in result.stdout and "centreline length" not in result.stdout


def test_the_policy_is_positional_and_the_old_policy_option_is_refused():
    """``sim run MODEL|lumen|random`` like ``check MODEL``; ``--policy`` was its old spelling."""
    args = ["--colon", "colon0", "--episodes", "2", "--json"]
    new = runner.invoke(app, ["sim", "run", "random", *args])
    assert new.exit_code == 0, new.output
    assert json.loads(new.stdout)["policy"] == "random"
    old = runner.invoke(app, ["sim", "run", "--policy", "random", *args])
    assert old.exit_code == 2 and "No such option: --policy" in old.stderr
    helped = runner.invoke(app, ["sim", "run", "--help"], env={"COLUMNS": "200"})
    assert "[MODEL|lumen|random]" in helped.stdout and "--policy" not in helped.stdout


def test_sim_outputs_name_a_model_by_its_path_from_here_and_label_the_metrics(tmp_path, monkeypatch):
    import shutil

    model = Path(__file__).resolve().parents[2] / "models" / "pool" / "lppo" / "lppo_colon3_s000.onnx"
    (tmp_path / "pool").mkdir()
    shutil.copy(model, tmp_path / "pool" / "m.onnx")
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(
        app, ["sim", "run", str(tmp_path / "pool" / "m.onnx"), "--episodes", "1", "--json"]
    )
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["policy"] == "pool/m.onnx"
    table = runner.invoke(app, ["sim", "run", "lumen", "--colon", "colon0", "--episodes", "1"])
    assert table.exit_code == 0, table.output
    for label in ("success", "contacts", "normalised distance", "path ratio"):
        assert label in table.stdout
    assert "normalized_distance" not in table.stdout and "mean_path_ratio" not in table.stdout


def test_a_command_that_runs_in_one_colon_refuses_a_list():
    result = runner.invoke(app, ["sim", "run", "--colon", "colon0,colon1"])
    assert result.exit_code == 2 and result.stderr.startswith("error: --colon takes one colon here")
