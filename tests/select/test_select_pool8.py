"""The shipped 8x8 pool (models/pool8, ``train --grid 8``) against models/expected.csv's exact MILP rows:
``select`` picks the grid8 properties from the 64 inputs and decides every pair."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.loaders import load_model

MODELS = Path(__file__).resolve().parents[2] / "models"
POOL8 = MODELS / "pool8"
PROPS = ["theta_up", "theta_down", "theta_left", "theta_right"]


def _expected() -> dict[tuple[str, str], str]:
    with open(MODELS / "expected.csv", newline="") as fh:
        return {
            (r["model"], r["property"]): r["expected"]
            for r in csv.DictReader(fh)
            if r["model"].startswith("pool8/")
        }


def test_the_8x8_pool_is_complete():
    models = sorted(p.relative_to(MODELS).as_posix() for p in POOL8.rglob("*.onnx"))
    assert len(models) == 6  # 2 PPO, 2 L-PPO, 2 L-PPO --certify
    assert sorted(_expected()) == sorted((m, p) for m in models for p in PROPS)
    for m in models:
        assert load_model(MODELS / m).network.input_dim == 64
        side = json.loads((MODELS / m).with_suffix(".json").read_text())
        assert side["config"]["grid"] == 8 and side["env_steps"] == 499712
        assert (MODELS / m).with_suffix(".csv").is_file()


def test_select_decides_the_8x8_pool_as_milp_does(tmp_path):
    # in this process (--workers 0): the verdicts are the point here; test_select_cli.py runs the workers
    args = ["select", str(POOL8), "--json", "--workers", "0", "--store", str(tmp_path / "s.sqlite")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output  # the certified policies are safe
    doc = json.loads(result.stdout)
    got = {
        (Path(m["path"]).resolve().relative_to(MODELS).as_posix(), r["property"]): r["status"]
        for m in doc["models"]
        for r in m["results"]
    }
    assert got == _expected()
    assert {Path(r["path"]).parent.name for m in doc["models"] for r in m["results"]} == {"grid8"}
    assert doc["table"]["lppo+certify"]["safe"] == 2 and doc["table"]["ppo"]["safe"] == 0
