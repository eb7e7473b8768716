"""``colonverify check --jobs N``: the same verdicts as one job, counterexamples replayed on the model file.

``FIRST_TRY_S = 0`` (monkeypatched) partitions every query at once, so these small queries exercise the
pieces in worker processes (a worker pool per query: a few seconds each, hence ``slow`` for the loops);
with the default first try they are decided in this process.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from inprocess import run_main
from nets import random_network
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.loaders import load_model
from colonverify.loaders.onnx import save_onnx
from colonverify.properties import load_property
from colonverify.verify import parallel

ROOT = Path(__file__).resolve().parents[2]
EXPECTED = {
    (row["model"], row["property"]): row["expected"]
    for row in csv.DictReader((ROOT / "models" / "expected.csv").open())
}
runner = CliRunner()


def _statuses(model: Path, *args: str) -> tuple[int, dict[str, dict]]:
    result = runner.invoke(app, ["check", str(model), "--json", *args])
    assert result.exit_code in (0, 1, 3), result.output
    return result.exit_code, {r["property"]: r for r in json.loads(result.stdout)["results"]}


@pytest.fixture
def partition_at_once(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(parallel, "FIRST_TRY_S", 0.0)


def test_jobs_gives_the_shipped_verdicts_without_starting_workers_on_easy_queries() -> None:
    for model in ("pool/lppo/lppo_colon3_s000.onnx",):
        code, one = _statuses(ROOT / "models" / model, "--method", "split")
        code2, two = _statuses(ROOT / "models" / model, "--method", "split", "--jobs", "2")
        assert code2 == code
        for name, r in two.items():
            assert r["status"] == one[name]["status"] == EXPECTED[model, name]
            assert "pieces" not in r["stats"]  # decided by the first try, in this process


@pytest.mark.slow
@pytest.mark.usefixtures("partition_at_once")
def test_pieces_in_workers_give_the_shipped_verdicts() -> None:
    model = "pool/lppo/lppo_colon3_s000.onnx"
    code, two = _statuses(ROOT / "models" / model, "--method", "split", "--jobs", "2")
    assert code == 1  # theta_down is violated
    for name, r in two.items():
        assert r["status"] == EXPECTED[model, name]
        assert r["stats"]["pieces"] == 2 * parallel.PIECES_PER_JOB


@pytest.mark.usefixtures("partition_at_once")
def test_a_counterexample_from_a_piece_lies_in_the_box_and_is_replayed_on_the_file() -> None:
    path = ROOT / "models" / "pool" / "lppo" / "lppo_colon3_s000.onnx"
    prop_path = ROOT / "properties" / "theta_down.vnnlib"
    _, two = _statuses(path, "-p", str(prop_path), "--method", "split", "--jobs", "2")
    r = two["theta_down"]
    assert r["status"] == "sat" and r["stats"]["pieces"] == 2 * parallel.PIECES_PER_JOB
    x = np.array(r["counterexample"]["input"])
    prop = load_property(prop_path)
    assert prop.regions[0].box.contains(x)
    y = load_model(path).runtime(x[None, :].astype(np.float64))[0]  # onnxruntime on the original bytes
    np.testing.assert_allclose(y, r["counterexample"]["output"], rtol=0, atol=1e-6)
    assert prop.margin(x, y) >= 0


@pytest.mark.slow
@pytest.mark.usefixtures("partition_at_once")
@pytest.mark.parametrize("seed", [0, 1])
def test_random_networks_get_the_same_verdicts_with_two_jobs(tmp_path: Path, seed: int) -> None:
    path = tmp_path / "net.onnx"
    save_onnx(random_network(np.random.default_rng(seed), [16, 24, 24, 5], scale=0.5), path)
    _, one = _statuses(path, "--method", "split", "--timeout", "10")
    _, two = _statuses(path, "--method", "split", "--timeout", "10", "--jobs", "2")
    decided = [k for k in one if {one[k]["status"], two[k]["status"]} <= {"sat", "unsat"}]
    assert len(decided) >= 3
    assert all(one[k]["status"] == two[k]["status"] for k in decided)
    assert all(two[k]["stats"]["pieces"] == 2 * parallel.PIECES_PER_JOB for k in two)


@pytest.mark.slow
def test_a_hard_query_on_two_jobs_keeps_to_its_timeout(tmp_path: Path) -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from colon_queries import policy_like

    path = tmp_path / "hard.onnx"
    save_onnx(policy_like([16, 64, 64, 64, 5], 1), path)  # theta_up: undecided after 10 s with one job
    prop = str(ROOT / "properties" / "theta_up.vnnlib")
    _, two = _statuses(path, "-p", prop, "--method", "split", "--timeout", "3", "--jobs", "2")
    r = two["theta_up"]
    assert r["status"] == "timeout" and r["stats"]["pieces"] == 2 * parallel.PIECES_PER_JOB
    assert r["time_s"] <= 3 + parallel.DEADLINE_SLACK_S + 0.5


def test_jobs_below_one_is_a_usage_error() -> None:
    model = ROOT / "models" / "pool" / "lppo" / "lppo_colon3_s000.onnx"
    proc = run_main(["check", str(model), "--jobs", "0"])
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert (
        proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: ") and "--jobs" in lines[0]
    )
