"""A results store path that names something else is refused and left as it is; only a database is rebuilt.

``select --store POOL/m.onnx`` (a typo) once renamed the model to ``m.onnx.corrupt-*`` and put a database
in its place. Now a file without the SQLite header is refused (exit 2), unless it is the pool's own
store, a file colonverify made (``owned``), which is moved aside and rebuilt as before; an SQLite file
that is damaged or has another schema is moved aside and rebuilt in either case.
"""

from __future__ import annotations

import os
import sqlite3
import stat
from pathlib import Path

import pytest
from typer.testing import CliRunner

from colonverify.atomic import check_output_path, write_atomic
from colonverify.cli import app
from colonverify.errors import UsageError
from colonverify.select.store import SQLITE_HEADER, Store


def test_a_file_that_is_no_sqlite_database_is_refused_and_untouched(tmp_path: Path) -> None:
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    with pytest.raises(UsageError, match=r"^\S*notes.txt: not an SQLite database"):
        Store(notes)  # the library names the file; the command line, the option it came from
    assert notes.read_text() == "my notes\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_select_names_the_option_of_a_store_or_an_eval_csv_it_refuses(tmp_path: Path) -> None:
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    res = CliRunner().invoke(app, ["select", "models/pool8", "--store", str(notes), "--workers", "0"])
    assert res.exit_code == 2 and res.stdout == ""
    assert res.stderr.splitlines() == [
        f"error: --store {notes}: not an SQLite database, so not a results store (left as it is)"
    ]
    res = CliRunner().invoke(app, ["select", "models/pool8", "--eval-csv", str(notes)])
    assert res.exit_code == 2 and res.stderr.startswith(f"error: --eval-csv {notes}: the evaluation CSV has")


def test_the_pools_own_store_is_moved_aside_even_when_it_is_no_database(tmp_path: Path) -> None:
    path = tmp_path / "results.sqlite"
    path.write_bytes(b"overwritten by something else " * 10)
    warnings: list[str] = []
    with Store(path, warn=warnings.append, owned=True) as store:
        assert store.count() == 0
    assert len(warnings) == 1 and "corrupt-" in warnings[0]
    assert path.read_bytes().startswith(SQLITE_HEADER)
    assert len(list(tmp_path.glob("results.sqlite.corrupt-*"))) == 1


def test_an_sqlite_database_of_another_schema_is_still_moved_aside(tmp_path: Path) -> None:
    path = tmp_path / "other.sqlite"
    with sqlite3.connect(path) as conn:
        conn.execute("CREATE TABLE results (model TEXT)")
    conn.close()
    warnings: list[str] = []
    Store(path, warn=warnings.append).close()
    assert len(warnings) == 1 and "another schema" in warnings[0]
    assert len(list(tmp_path.glob("other.sqlite.corrupt-*"))) == 1


def test_an_empty_file_is_a_new_store(tmp_path: Path) -> None:
    path = tmp_path / "results.sqlite"
    path.touch()
    warnings: list[str] = []
    Store(path, warn=warnings.append).close()
    assert warnings == [] and path.read_bytes().startswith(SQLITE_HEADER)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs mkfifo")
def test_a_fifo_is_neither_a_store_nor_an_output_file(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(UsageError, match="not a regular file"):
        Store(fifo, owned=True)
    with pytest.raises(UsageError, match="--csv .*fifo: not a regular file"):
        check_output_path(fifo, "--csv")
    with pytest.raises(UsageError, match="not a regular file"):
        write_atomic(fifo, "data")  # never renamed over it, even without the check first
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo"]


def test_check_output_path_can_leave_the_folders_to_the_write(tmp_path: Path) -> None:
    target = tmp_path / "new" / "deep" / "r.txt"
    assert check_output_path(target, "--result-file", create=False) == target
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "afile").write_text("x")
    with pytest.raises(UsageError, match="afile is not a folder"):
        check_output_path(tmp_path / "afile" / "sub" / "r.txt", "--result-file", create=False)
    write_atomic(target, "unsat\n")
    assert target.read_text() == "unsat\n"
