"""One pool-discovery rule for ``select`` and ``eval`` (``colonverify.pool.pool_files``)."""

from __future__ import annotations

from pathlib import Path

import pytest
from pools import write_model

from colonverify.errors import UsageError
from colonverify.pool import pool_files, read_sidecar
from colonverify.select import discover


def find_models(path: Path) -> list[Path]:
    """The model files of a pool (``pool_files``), which ``discover`` gives their sidecars and groups."""
    return pool_files(path)[0]


def test_eval_and_select_find_the_same_models(tiny_pool: Path) -> None:
    write_model(tiny_pool / ".colonverify", "stored", 1)  # hidden folder: skipped by both
    write_model(tiny_pool / "ppo", ".hidden", 2)  # hidden file: skipped by both
    (tiny_pool / "ppo" / "notes.txt").write_text("not a model")
    found = find_models(tiny_pool)
    assert found == [m.path for m in discover(tiny_pool)]
    assert [p.relative_to(tiny_pool).as_posix() for p in found] == [
        "extra/nosidecar.onnx",
        "lppo/lppo_s0.onnx",
        "lppo/lppo_s1.onnx",
        "ppo/ppo_s0.onnx",
        "ppo/ppo_s1.onnx",
    ]
    one = tiny_pool / "lppo" / "lppo_s0.onnx"
    assert find_models(one) == [one] == [m.path for m in discover(one)]
    assert read_sidecar(one)["algo"] == "lppo"
    assert read_sidecar(tiny_pool / "extra" / "nosidecar.onnx") is None


@pytest.mark.parametrize("make", ["missing", "empty", "not-a-model"])
def test_eval_and_select_refuse_the_same_paths(tmp_path: Path, make: str) -> None:
    path = tmp_path / "pool"
    if make == "empty":
        path.mkdir()
    elif make == "not-a-model":
        path = tmp_path / "notes.txt"
        path.write_text("x")
    for find in (find_models, discover):
        with pytest.raises(UsageError, match=str(path.name)):
            find(path)
