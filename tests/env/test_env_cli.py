"""``colonverify sim`` through the real CLI app."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from colonverify.cli import app

runner = CliRunner()


def test_sim_run_json_keys():
    result = runner.invoke(
        app, ["sim", "run", "--colon", "colon0", "--policy", "lumen", "--episodes", "3", "--json"]
    )
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert {"success_rate", "mean_steps", "mean_contacts", "normalized_distance"} <= set(data)
    assert data["episodes"] == 3 and data["success_rate"] == 1.0


def test_sim_run_bad_colon_is_one_line_exit_2():
    result = runner.invoke(app, ["sim", "run", "--colon", "colon9", "--json"])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: unknown colon 'colon9'")
    assert result.stdout == ""


def test_sim_run_bad_model_is_exit_2(tmp_path):
    bad = tmp_path / "policy.onnx"
    bad.write_bytes(b"not an onnx file")
    result = runner.invoke(app, ["sim", "run", "--colon", "colon0", "--policy", str(bad)])
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and str(bad) in result.stderr


def test_sim_bench_json():
    result = runner.invoke(app, ["sim", "bench", "--envs", "8", "--steps", "20", "--json"])
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert data["steps_per_s"] > 0 and data["envs"] == 8


def test_sim_render_writes_png(tmp_path):
    out = tmp_path / "run.png"
    result = runner.invoke(
        app, ["sim", "render", "--colon", "colon0", "--policy", "lumen", "--out", str(out), "--frames", "2"]
    )
    assert result.exit_code == 0, result.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "contacts:" in result.stdout and "success: True" in result.stdout
