"""``colonverify train`` / ``colonverify eval`` end to end through the Typer app (CleanRL-style tiny runs)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.train.ppo import DIAGNOSTICS

runner = CliRunner()
TINY = ["--total-timesteps", "256", "--eval-episodes", "3", "--workers", "1", "--no-progress"]


def _train(out, *extra):
    return runner.invoke(app, ["train", "--colon", "colon0", "--output", str(out), *TINY, *extra])


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    root = tmp_path_factory.mktemp("pool")
    for algo in ("ppo", "lppo"):
        result = _train(root / algo, "--algo", algo, "--seeds", "0-1", "--json")
        assert result.exit_code == 0, result.output
    return root


def test_train_writes_onnx_and_sidecar(pool):
    files = sorted(p.name for p in (pool / "lppo").iterdir())
    assert files == [
        "lppo_colon0_s000.csv",
        "lppo_colon0_s000.json",
        "lppo_colon0_s000.onnx",
        "lppo_colon0_s001.csv",
        "lppo_colon0_s001.json",
        "lppo_colon0_s001.onnx",
    ]
    side = json.loads((pool / "lppo" / "lppo_colon0_s001.json").read_text())
    assert side["algo"] == "lppo" and side["seed"] == 1 and side["env_steps"] == 256
    assert side["config"]["lagrange"]["cost_limit"] == 25.0


def test_rerun_skips_finished_seeds(pool):
    result = _train(pool / "ppo", "--algo", "ppo", "--seeds", "0-2", "--json")
    assert result.exit_code == 0, result.output
    statuses = [row["status"] for row in json.loads(result.stdout)]
    assert statuses == ["skipped", "skipped", "trained"]


def test_eval_json_rows_and_plot(pool, tmp_path):
    png, csv = tmp_path / "curves.png", tmp_path / "rows.csv"
    result = runner.invoke(
        app,
        [
            "eval",
            str(pool),
            "--colon",
            "colon0,colon1",
            "--episodes",
            "2",
            "--json",
            "--curves",
            str(png),
            "--csv",
            str(csv),
        ],
    )
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert len(rows) >= 8 and {r["algo"] for r in rows} == {"ppo", "lppo"}
    for row in rows:
        assert {"model", "algo", "colon", "success_rate", "mean_contacts", "normalized_distance"} <= set(row)
    assert png.stat().st_size > 1000 and csv.read_text().startswith("model,path,group,algo,seed,colon")


def test_eval_table_on_one_model(pool):
    model = pool / "lppo" / "lppo_colon0_s000.onnx"
    result = runner.invoke(app, ["eval", str(model), "--colon", "colon0", "--episodes", "2"])
    assert result.exit_code == 0, result.output
    assert "lppo_colon0_s000" in result.stdout and "std" not in result.stdout  # one model: no spread


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--algo", "sac"], "--algo"),
        (["--colon", "colon9"], "colon9"),
        (["--seeds", "3-1"], "--seeds"),
        (["--lagrange", "magic"], "--lagrange"),
        (["--hidden", "64,x"], "--hidden"),
        (["--cost-limit", "0"], "--cost-limit"),
        (["--population", "0"], "--population"),
        (["--population", "many"], "--population"),
        (["--device", "tpu"], "--device"),
    ],
)
def test_train_bad_input_is_one_line_exit_2(tmp_path, args, fragment):
    result = runner.invoke(app, ["train", "--output", str(tmp_path / "p"), *TINY, *args])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and fragment in lines[0]


def test_train_out_is_a_file_exit_2(tmp_path):
    f = tmp_path / "f.txt"
    f.write_text("x")
    result = runner.invoke(app, ["train", "--output", str(f), *TINY])
    assert result.exit_code == 2 and "is a file" in result.stderr


def test_eval_missing_pool_exit_2(tmp_path):
    result = runner.invoke(app, ["eval", str(tmp_path / "nothing")])
    assert result.exit_code == 2 and result.stderr.startswith("error: ")


def test_train_device_cuda_without_a_gpu_exit_2(tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA device")
    result = runner.invoke(app, ["train", "--output", str(tmp_path / "p"), *TINY, "--device", "cuda"])
    assert result.exit_code == 2 and not (tmp_path / "p").exists()
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --device cuda")


@pytest.mark.slow
def test_train_population_groups_end_to_end(tmp_path, monkeypatch):
    """``--population 2``: seeds 0-2 train as a group of two and a group of one; a re-run skips them."""
    import sys
    import types

    from colonverify.train.ppo import train

    calls = []

    def train_population(configs, progress=None, device="cpu"):  # stand-in for the batched learner
        calls.append([c.seed for c in configs])
        return [train(c) for c in configs]

    module = types.ModuleType("colonverify.train.population")
    module.train_population = train_population
    monkeypatch.setitem(sys.modules, "colonverify.train.population", module)
    out = tmp_path / "pool"
    result = _train(out, "--algo", "ppo", "--seeds", "0-2", "--population", "2", "--json")
    assert result.exit_code == 0, result.output
    assert [r["status"] for r in json.loads(result.stdout)] == ["trained"] * 3 and calls == [[0, 1]]
    assert len(list(out.glob("*.onnx"))) == len(list(out.glob("*.json"))) == 3
    again = _train(out, "--algo", "ppo", "--seeds", "0-3", "--population", "auto", "--json")
    assert [r["status"] for r in json.loads(again.stdout)] == ["skipped"] * 3 + ["trained"]


def test_train_help_shows_the_population_default():
    from colonverify.train.seeds import DEFAULT_POPULATION

    result = runner.invoke(app, ["train", "--help"], env={"COLUMNS": "200"})
    assert "--population" in result.stdout and "--device" in result.stdout
    line = next(l for l in result.stdout.splitlines() if "--population " in l and "N or auto" in l)
    assert f"[default: {DEFAULT_POPULATION}]" in line


@pytest.mark.slow
def test_real_population_cli_writes_the_same_policies_as_solo_training(tmp_path):
    """``--population 3`` through the real batched learner: every ONNX byte-identical to ``--population 1``,
    and the sidecars carry CleanRL's diagnostics."""
    solo, pop = tmp_path / "solo", tmp_path / "pop"
    for out, k in ((solo, "1"), (pop, "3")):
        args = ("--algo", "lppo", "--seeds", "0-2", "--population", k, "--total-timesteps", "8192")
        result = _train(out, *args)
        assert result.exit_code == 0, result.output
    names = sorted(p.name for p in solo.glob("*.onnx"))
    assert names == sorted(p.name for p in pop.glob("*.onnx")) and len(names) == 3
    for name in names:
        assert (solo / name).read_bytes() == (pop / name).read_bytes(), name
    curve = json.loads((pop / names[0]).with_suffix(".json").read_text())["curve"]
    for key in DIAGNOSTICS:
        assert len(curve[key]) == len(curve["update"]), key


@pytest.mark.slow
def test_train_says_what_it_rounded_writes_a_csv_log_and_force_retrains(tmp_path):
    out = tmp_path / "p"
    first = runner.invoke(
        app, ["train", "--colon", "colon0", "--output", str(out), *TINY, "--total-timesteps", "300"]
    )
    assert first.exit_code == 0, first.output
    assert "--total-timesteps 300 is trained as 288 env steps" in first.stderr
    log = (out / "lppo_colon0_s000.csv").read_text().splitlines()
    assert log[0].split(",")[:3] == ["update", "env_steps", "return"] and len(log) == 2  # one update
    onnx = out / "lppo_colon0_s000.onnx"
    before = onnx.stat().st_mtime_ns
    again = _train(out, "--json")
    assert json.loads(again.stdout)[0]["status"] == "skipped" and onnx.stat().st_mtime_ns == before
    forced = _train(out, "--json", "--force")
    assert json.loads(forced.stdout)[0]["status"] == "trained" and onnx.stat().st_mtime_ns != before


@pytest.mark.slow
def test_eval_colon_is_repeatable_and_comma_separated_and_the_old_colons_is_refused(
    pool, tmp_path, monkeypatch
):
    model = pool / "ppo" / "ppo_colon0_s000.onnx"
    monkeypatch.chdir(pool)
    ways = (["--colon", "colon0,colon1"], ["--colon", "colon0", "--colon", "colon1"])
    docs = []
    for way in ways:
        result = runner.invoke(app, ["eval", str(model), *way, "--episodes", "1", "--json"])
        assert result.exit_code == 0, result.output
        docs.append(json.loads(result.stdout))
    assert docs[0] == docs[1] and [r["colon"] for r in docs[0]] == ["colon0", "colon1"]
    old = runner.invoke(app, ["eval", str(model), "--colons", "colon0,colon1", "--episodes", "1"])
    assert old.exit_code == 2 and "No such option: --colons" in old.stderr
    assert docs[0][0]["path"] == "ppo/ppo_colon0_s000.onnx"  # as typed from the current folder
    table = runner.invoke(app, ["eval", str(model), "--colon", "colon0", "--episodes", "1"])
    shown = " ".join(table.stdout.split())  # a two-line header: normalised / distance
    assert "normalised" in shown and "distance" in shown and "normalized_distance" not in table.stdout
    helped = runner.invoke(app, ["eval", "--help"], env={"COLUMNS": "200"})
    assert "--colon " in helped.stdout and "--colons" not in helped.stdout
    bad = runner.invoke(app, ["eval", str(model), "--colon", "colon0,colon9"])
    assert bad.exit_code == 2 and bad.stderr.startswith("error: unknown colon 'colon9'")


def test_train_runs_in_one_colon():
    result = runner.invoke(app, ["train", "--colon", "colon0,colon1", *TINY])
    assert result.exit_code == 2 and result.stderr.startswith("error: --colon takes one colon here")
