"""Output targets the user named are never destroyed, and a run that fails on bad input leaves nothing.

Found by fuzzing: a FIFO given as ``--result-file`` was replaced by a regular file, a model or a text file
given as ``--store`` was renamed aside and replaced by a database, ``--report notes.txt`` was overwritten
with HTML, and a run that exited 2 left a results store or empty folders behind. Each probe runs the real
entry point and checks the one ``error:`` line, that the target is exactly as it was, and that nothing
new exists.
"""

from __future__ import annotations

import os
import sqlite3
import stat
from pathlib import Path

import pytest
from contract_helpers import (
    THETA_UP,
    assert_nothing_astray,
    assert_success,
    assert_usage_error,
    cli,
    tiny_model,
)


def _select(pool: Path, tmp: Path, *extra: str):
    args = ["select", str(pool), "-p", str(THETA_UP), "--workers", "0", "--no-progress", *extra]
    return cli(args, tmp / "home", tmp)


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


@pytest.fixture
def pool(tmp_path: Path) -> Path:
    tiny_model(tmp_path / "pool" / "m.onnx", 10, safe=True)
    return tmp_path / "pool"


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs mkfifo")
def test_check_refuses_a_fifo_result_file_before_verifying(pool: Path, tmp_path: Path) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    proc = cli(
        ["check", str(pool / "m.onnx"), str(THETA_UP), "--result-file", str(fifo)],
        tmp_path / "home",
        tmp_path,
    )
    assert_usage_error(proc, "--result-file", "not a regular file")
    assert proc.stdout == ""  # refused before the verification: no table
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode), "the FIFO was replaced"


@pytest.mark.parametrize("target", ["model", "notes"])
def test_select_refuses_a_store_that_is_not_an_sqlite_database(
    pool: Path, tmp_path: Path, target: str
) -> None:
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    store = pool / "m.onnx" if target == "model" else notes
    before = {"pool": _snapshot(pool), "notes": notes.read_bytes()}
    proc = _select(pool, tmp_path, "--store", str(store))
    assert_usage_error(proc, str(store.name), "not an SQLite database")
    assert {"pool": _snapshot(pool), "notes": notes.read_bytes()} == before, "the file was moved or changed"
    assert not list(tmp_path.rglob("*.corrupt-*"))
    assert_nothing_astray(tmp_path, home=tmp_path / "home")


def test_select_takes_an_empty_file_as_a_new_store(pool: Path, tmp_path: Path) -> None:
    store = tmp_path / "results.sqlite"
    store.touch()
    assert assert_success(_select(pool, tmp_path, "--store", str(store)), (0,)) == []
    with sqlite3.connect(store) as conn:
        assert conn.execute("SELECT COUNT(*) FROM results").fetchone()[0] == 1


def test_select_refuses_an_existing_non_html_file_as_report(pool: Path, tmp_path: Path) -> None:
    keep = tmp_path / "keep.txt"
    keep.write_text("keep me\n")
    proc = _select(pool, tmp_path, "--report", str(keep))
    assert_usage_error(proc, "--report", "keep.txt")
    assert keep.read_text() == "keep me\n"
    assert not (pool / ".colonverify").exists(), "the work started before the report was checked"


def test_select_of_a_pool_where_nothing_loads_leaves_no_store(tmp_path: Path) -> None:
    pool = tmp_path / "pool"
    pool.mkdir()
    (pool / "bad.onnx").write_bytes(b"")
    proc = _select(pool, tmp_path)
    assert_usage_error(proc, "no model of the pool could be verified")
    assert not (pool / ".colonverify").exists()
    elsewhere = tmp_path / "new" / "deep" / "results.sqlite"
    proc = _select(pool, tmp_path, "--store", str(elsewhere))
    assert_usage_error(proc, "no model of the pool could be verified")
    assert not (tmp_path / "new").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["home", "pool"]


def test_select_of_a_partly_broken_pool_keeps_its_new_store(pool: Path, tmp_path: Path) -> None:
    (pool / "bad.onnx").write_bytes(b"")
    store = tmp_path / "new" / "results.sqlite"
    assert len(assert_success(_select(pool, tmp_path, "--store", str(store)), (0,))) == 1  # bad.onnx
    with sqlite3.connect(store) as conn:
        assert conn.execute("SELECT COUNT(*) FROM results").fetchone()[0] == 1


def test_check_makes_the_result_folders_only_when_it_writes_the_result(pool: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"")
    result = tmp_path / "newdir" / "sub" / "r.txt"
    proc = cli(["check", str(bad), str(THETA_UP), "--result-file", str(result)], tmp_path / "home", tmp_path)
    assert_usage_error(proc, "bad.onnx")
    assert not (tmp_path / "newdir").exists()
    proc = cli(
        ["check", str(pool / "m.onnx"), str(THETA_UP), "--result-file", str(result)],
        tmp_path / "home",
        tmp_path,
    )
    assert_success(proc, (0,))
    assert result.read_text().strip() == "unsat"  # VNN-COMP: the property holds


@pytest.mark.parametrize(
    "args",
    [
        ["check", "m.onnx", "--jobs", "99999999999999999999"],
        ["select", "pool", "--jobs", "100000"],
        ["select", "pool", "--workers", "100000"],
        ["train", "--workers", "100000"],
    ],
    ids=lambda a: f"{a[0]} {a[-2]}",
)
def test_a_worker_count_beyond_the_bound_is_one_error_line(tmp_path: Path, args: list[str]) -> None:
    proc = cli(args, tmp_path / "home", tmp_path, timeout=30)
    assert_usage_error(proc, args[-2], "less than or equal to")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["home"]
