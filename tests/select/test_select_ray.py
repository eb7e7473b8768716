"""``--executor ray`` on a local Ray: the same answers as the local executor; the driver writes the store."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pools import write_model
from typer.testing import CliRunner

from colonverify.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.mark.slow  # Ray start-up and worker imports: about a minute on a loaded 2-core machine
def test_select_with_ray_matches_local(ray_local, tiny_pool: Path) -> None:
    (tiny_pool / "ppo" / "broken.onnx").write_bytes(b"garbage")
    result = runner.invoke(app, ["select", str(tiny_pool), "--json", "--executor", "ray", "--workers", "2"])
    assert result.exit_code == 0, result.output
    on_ray = json.loads(result.stdout)
    assert on_ray["run"]["verified"] == 24 and on_ray["run"]["stored"] == 20
    local = json.loads(
        runner.invoke(app, ["select", str(tiny_pool), "--json", "--workers", "0", "--rebuild"]).stdout
    )
    assert on_ray["table"] == local["table"] and on_ray["selected"] == local["selected"]
    assert [[r["status"] for r in m["results"]] for m in on_ray["models"]] == [
        [r["status"] for r in m["results"]] for m in local["models"]
    ]
    warm = json.loads(runner.invoke(app, ["select", str(tiny_pool), "--json", "--executor", "ray"]).stdout)
    assert warm["run"]["reused"] == 20 and warm["run"]["verified"] == 4  # only the broken file is retried


@pytest.mark.slow
def test_ray_model_swapped_during_select(ray_local, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import colonverify.select as select_mod

    model = write_model(tmp_path / "pool" / "g", "m", 0)  # unsafe
    write_model(tmp_path / "pool" / "g", "other", 1)  # untouched: an all-broken pool would exit 2
    safe = write_model(tmp_path / "blobs", "safe", 10, safe=True).read_bytes()
    original = select_mod.run_tasks

    def swap_then_run(*args, **kwargs):  # after the driver hashed the pool, before the bytes are shipped
        model.write_bytes(safe)
        return original(*args, **kwargs)

    monkeypatch.setattr(select_mod, "run_tasks", swap_then_run)
    result = runner.invoke(app, ["select", str(tmp_path / "pool"), "--json", "--executor", "ray"])
    assert result.exit_code == 1, result.output
    m = next(m for m in json.loads(result.stdout)["models"] if m["path"] == str(model))
    assert not m["safe"] and all("changed during the run" in r["reason"] for r in m["results"])


@pytest.mark.slow
def test_train_with_ray(ray_local, tmp_path: Path) -> None:
    out = tmp_path / "pool"
    args = [
        "train",
        "--algo",
        "ppo",
        "--seeds",
        "0-1",
        "-o",
        str(out),
        "--total-timesteps",
        "256",
        "--eval-episodes",
        "1",
        "--executor",
        "ray",
        "--no-progress",
        "--json",
    ]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert [r["status"] for r in json.loads(result.stdout)] == ["trained", "trained"]
    assert sorted(p.name for p in out.iterdir()) == [
        "ppo_colon3_s000.csv",
        "ppo_colon3_s000.json",
        "ppo_colon3_s000.onnx",
        "ppo_colon3_s001.csv",
        "ppo_colon3_s001.json",
        "ppo_colon3_s001.onnx",
    ]
    again = json.loads(runner.invoke(app, args).stdout)
    assert [r["status"] for r in again] == ["skipped", "skipped"]
