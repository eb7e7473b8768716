"""``select --jobs N``: query-level parallelism only on cores that no (model, property) pair can use."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from pools import write_model
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.loaders.onnx import save_onnx
from colonverify.select.run import query_jobs
from colonverify.verify.parallel import PIECES_PER_JOB

ROOT = Path(__file__).resolve().parents[2]
THETA_UP = str(ROOT / "properties" / "theta_up.vnnlib")
runner = CliRunner()


def test_queries_get_only_the_cores_that_the_pairs_leave_idle() -> None:
    assert query_jobs(jobs=2, workers=2, tasks=1) == 2
    assert query_jobs(jobs=4, workers=8, tasks=3) == 2  # 3 pairs on 8 cores: 2 each, 2 cores spare
    assert query_jobs(jobs=2, workers=2, tasks=2) == 1  # as many pairs as workers: model-level only
    assert query_jobs(jobs=2, workers=2, tasks=300) == 1
    assert query_jobs(jobs=1, workers=16, tasks=1) == 1  # the default: off
    assert query_jobs(jobs=2, workers=0, tasks=1) == 1  # in this process


def _results(pool: Path, store: Path, *args: str) -> list[dict]:
    args = ("-p", THETA_UP, "--json", "--store", str(store), "--method", "split", *args)
    result = runner.invoke(app, ["select", str(pool), *args])
    assert result.exit_code in (0, 1), result.output
    return [r for m in json.loads(result.stdout)["models"] for r in m["results"]]


def test_a_pool_as_large_as_the_workers_verifies_each_pair_in_one_process(tmp_path: Path) -> None:
    pool = tmp_path / "pool"
    for seed in range(2):
        write_model(pool, f"m{seed}", seed)
    results = _results(pool, tmp_path / "s.sqlite", "--workers", "2", "--jobs", "2")
    assert len(results) == 2 and all("pieces" not in r["stats"] for r in results)


@pytest.mark.slow
def test_one_hard_pair_on_two_workers_is_split_and_gets_the_same_verdict(tmp_path: Path) -> None:
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from colon_queries import policy_like

    pool = tmp_path / "pool"
    pool.mkdir()
    save_onnx(policy_like([16, 64, 64, 64, 5], 8), pool / "hard.onnx")  # theta_up: unsat after a 0.7 s search
    (one,) = _results(pool, tmp_path / "one.sqlite", "--workers", "2")
    (two,) = _results(pool, tmp_path / "two.sqlite", "--workers", "2", "--jobs", "2")
    assert one["status"] == two["status"] == "unsat"
    assert "pieces" not in one["stats"] and two["stats"]["pieces"] == 2 * PIECES_PER_JOB
