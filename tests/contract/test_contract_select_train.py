"""The CLI contract of ``select``, ``train`` and ``eval`` under bad options, bad outputs and a bad store.

Each probe runs the real entry point (``python -m colonverify``) with ``$HOME`` set to an empty folder and
checks the exit code, the stderr lines (exactly one ``error:`` line for bad input, ``warning:`` lines
for what was repaired), that no traceback is shown and that nothing is written astray.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest
from contract_helpers import (
    ROOT,
    THETA_UP,
    assert_nothing_astray,
    assert_success,
    assert_usage_error,
    cli,
    tiny_model,
)
from suite import fast_and_slow


@pytest.fixture
def pool(tmp_path: Path) -> Path:
    """pool/g: one safe and one unsafe model (verified against theta_up in about a second)."""
    tiny_model(tmp_path / "pool" / "g" / "safe.onnx", 10, safe=True)
    tiny_model(tmp_path / "pool" / "g" / "unsafe.onnx", 0)
    return tmp_path / "pool"


def select(pool: Path, tmp: Path, *extra: str) -> tuple:
    args = ["select", str(pool), "-p", str(THETA_UP), "--workers", "0", "--no-progress", *extra]
    return cli(args, tmp / "home", tmp)


def _store(pool: Path) -> Path:
    return pool / ".colonverify" / "results.sqlite"


# ---------------------------------------------------------------- output targets (validated before the work)

BAD_OUTPUTS = {
    "csv-is-a-directory": (["--csv", "{tmp}"], "is a directory"),
    "csv-under-a-file": (["--csv", "{tmp}/afile/x.csv"], "--csv"),
    "csv-read-only-place": (["--csv", "/proc/colonverify-probe/x.csv"], "--csv"),
    "report-under-a-file": (["--report", "{tmp}/afile/report"], "--report"),
    "report-html-is-a-directory": (["--report", "{tmp}/adir.html"], "--report"),
    "export-safe-is-a-file": (["--export-safe", "{tmp}/afile"], "--export-safe"),
    "store-is-a-directory": (["--store", "{tmp}"], "--store"),
    "store-under-a-file": (["--store", "{tmp}/afile/results.sqlite"], "--store"),
    "eval-csv-missing": (["--eval-csv", "{tmp}/missing.csv"], "--eval-csv"),
    "eval-csv-wrong-columns": (["--eval-csv", "{tmp}/afile"], "--eval-csv"),
}


@pytest.mark.parametrize(
    "case", fast_and_slow(sorted(BAD_OUTPUTS), fast={"csv-is-a-directory", "store-under-a-file"})
)
def test_select_bad_output_exits_2_before_the_work(pool: Path, tmp_path: Path, case: str) -> None:
    (tmp_path / "afile").write_text("not a folder\n")
    (tmp_path / "adir.html").mkdir()
    args, needle = BAD_OUTPUTS[case]
    proc = select(pool, tmp_path, *[a.format(tmp=tmp_path) for a in args])
    assert_usage_error(proc, needle)
    assert not _store(pool).exists(), "the work started before the output was checked"
    assert_nothing_astray(tmp_path / "pool", home=tmp_path / "home")


@pytest.mark.slow
def test_select_outputs_into_missing_folders_and_onto_an_existing_report(pool: Path, tmp_path: Path) -> None:
    report = tmp_path / "old.html"
    report.write_text("<html>an old report</html>")
    args = ["--csv", f"{tmp_path}/new/deep/sel.csv", "--report", str(report)]
    proc = select(pool, tmp_path, *args, "--export-safe", f"{tmp_path}/deploy/here")
    assert assert_success(proc, (0,)) == []
    assert (tmp_path / "new" / "deep" / "sel.csv").read_text().startswith("model,group,property,status")
    assert "Table II" in report.read_text()  # overwritten whole
    assert (tmp_path / "deploy" / "here" / "g__safe.onnx").is_file()
    assert_nothing_astray(tmp_path, home=tmp_path / "home")


# ---------------------------------------------------------------- the results store


def _fill_store(pool: Path, tmp: Path) -> int:
    assert_success(select(pool, tmp), (0,))
    with sqlite3.connect(_store(pool)) as conn:
        return conn.execute("SELECT COUNT(*) FROM results").fetchone()[0]


def _garbage(store: Path) -> None:
    store.write_bytes(b"this is not an SQLite database, it was overwritten by something else " * 100)


def _truncated(store: Path) -> None:
    with sqlite3.connect(store) as conn:  # a store of several pages, then cut in the middle
        conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        conn.execute("CREATE TABLE padding (x TEXT)")
        conn.executemany("INSERT INTO padding VALUES (?)", [("x" * 500,)] * 200)
    store.write_bytes(store.read_bytes()[: store.stat().st_size // 2 + 100])


def _other_schema(store: Path) -> None:
    store.unlink()
    with sqlite3.connect(store) as conn:
        conn.execute("CREATE TABLE results (model TEXT, verdict TEXT)")
        conn.execute("INSERT INTO results VALUES ('m', '{}')")


def _newer_schema_version(store: Path) -> None:
    with sqlite3.connect(store) as conn:
        conn.execute("UPDATE meta SET value='99' WHERE key='schema_version'")


BAD_STORES = {
    "garbage": (_garbage, "not a readable results store"),
    "truncated": (_truncated, "results.sqlite"),
    "other-schema": (_other_schema, "another schema"),
    "newer-schema-version": (_newer_schema_version, "schema version 99"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", fast_and_slow(sorted(BAD_STORES), fast={"garbage"}))
def test_a_bad_store_is_moved_aside_with_one_warning_and_rebuilt(
    pool: Path, tmp_path: Path, case: str
) -> None:
    _fill_store(pool, tmp_path)
    spoil, needle = BAD_STORES[case]
    spoil(_store(pool))
    proc = select(pool, tmp_path, "--json")
    warnings = assert_success(proc, (0,))
    assert len(warnings) == 1 and needle in warnings[0] and "corrupt-" in warnings[0], proc.stderr
    assert len([line for line in proc.stderr.splitlines() if line.strip()]) == 1
    doc = json.loads(proc.stdout)
    # paths are written as typed from the working directory (colonverify.paths.display_path)
    assert (tmp_path / doc["run"]["store"]).resolve() == _store(pool).resolve()
    assert doc["run"]["verified"] == 2
    aside = list(_store(pool).parent.glob("results.sqlite.corrupt-*"))
    assert [p for p in aside if not p.name.endswith(("-wal", "-shm"))], "the bad store was not kept aside"
    again = select(pool, tmp_path, "--json")  # the fresh store is used: no warning, everything reused
    assert assert_success(again, (0,)) == [] and json.loads(again.stdout)["run"]["reused"] == 2
    assert_nothing_astray(tmp_path, home=tmp_path / "home")


@pytest.mark.slow
def test_a_verdict_row_with_invalid_json_is_verified_again(pool: Path, tmp_path: Path) -> None:
    assert _fill_store(pool, tmp_path) == 2
    with sqlite3.connect(_store(pool)) as conn:
        conn.execute("UPDATE results SET verdict_json = '{\"status\": \"uns' WHERE status = 'unsat'")
    proc = select(pool, tmp_path, "--json")
    warnings = assert_success(proc, (0,))
    assert len(warnings) == 1 and "invalid JSON" in warnings[0]
    doc = json.loads(proc.stdout)
    assert (doc["run"]["reused"], doc["run"]["verified"]) == (1, 1) and len(doc["selected"]) == 1
    again = select(pool, tmp_path, "--json")  # the row was replaced
    assert assert_success(again, (0,)) == [] and json.loads(again.stdout)["run"]["reused"] == 2


@pytest.mark.slow
def test_an_unwritable_pool_store_is_refused_not_moved_to_home(pool: Path, tmp_path: Path) -> None:
    (pool / ".colonverify").write_text("a file where the store folder should be")
    proc = select(pool, tmp_path)
    assert_usage_error(proc, "results store", "--store")
    assert_nothing_astray(tmp_path, home=tmp_path / "home")
    ok = select(pool, tmp_path, "--store", str(tmp_path / "elsewhere.sqlite"))  # the way out it names
    assert_success(ok, (0,))
    assert_nothing_astray(tmp_path, home=tmp_path / "home")


# ---------------------------------------------------------------- errors are not verdicts


@pytest.mark.slow
def test_an_all_broken_pool_exits_2_naming_the_pool(tmp_path: Path) -> None:
    pool = tmp_path / "broken"
    pool.mkdir()
    (pool / "a.onnx").write_bytes(b"not an onnx file")
    (pool / "b.pt").write_bytes(b"")
    proc = select(pool, tmp_path, "--csv", str(tmp_path / "sel.csv"))
    line = assert_usage_error(proc, str(pool), "a.onnx")
    assert "no model of the pool could be verified" in line
    assert not (tmp_path / "sel.csv").exists()
    assert_nothing_astray(tmp_path, home=tmp_path / "home")


def test_a_partly_broken_pool_warns_and_carries_the_error_status(pool: Path, tmp_path: Path) -> None:
    (pool / "g" / "bad.onnx").write_bytes(b"garbage")
    proc = select(pool, tmp_path, "--json", "--csv", str(tmp_path / "sel.csv"))
    warnings = assert_success(proc, (0,))
    assert len(warnings) == 1 and "bad.onnx" in warnings[0]
    doc = json.loads(proc.stdout)
    assert doc["table"]["g"]["errors"] == 1 and doc["table"]["g"]["undecided"] == 0
    bad = next(m for m in doc["models"] if m["path"].endswith("bad.onnx"))
    assert bad["broken"] and [r["status"] for r in bad["results"]] == ["error"]
    rows = (tmp_path / "sel.csv").read_text().splitlines()
    bad_row = f"{(pool / 'g' / 'bad.onnx').relative_to(tmp_path).as_posix()},g,theta_up,error,"
    assert any(r.startswith(bad_row) for r in rows), rows
    with sqlite3.connect(_store(pool)) as conn:  # errors are never stored
        assert conn.execute("SELECT COUNT(*) FROM results WHERE status = 'error'").fetchone()[0] == 0


# ---------------------------------------------------------------- smaller items


@pytest.mark.slow
def test_a_property_given_in_both_formats_counts_once(pool: Path, tmp_path: Path) -> None:
    toml = ROOT / "properties" / "theta_up.toml"
    proc = select(pool, tmp_path, "-p", str(toml), "--json")
    assert_success(proc, (0,))
    doc = json.loads(proc.stdout)
    assert doc["properties"] == ["theta_up"] and doc["table"]["g"]["theta_up"] == 1
    assert all(len(m["results"]) == 1 for m in doc["models"])


@pytest.mark.slow
def test_export_names_never_collide(tmp_path: Path) -> None:
    pool = tmp_path / "pool"
    tiny_model(pool / "a" / "b.onnx", 10, safe=True)
    tiny_model(pool / "a__b.onnx", 11, safe=True)
    proc = select(pool, tmp_path, "--export-safe", str(tmp_path / "deploy"))
    assert_success(proc, (0,))
    exported = json.loads((tmp_path / "deploy" / "selection.json").read_text())["selected"]
    assert len(exported) == 2 and len(set(exported)) == 2
    certs = sorted((tmp_path / "deploy").glob("*.certificate.json"))
    assert len(certs) == 2
    shas = {json.loads(c.read_text())["sha256"] for c in certs}
    assert len(shas) == 2  # each certificate describes its own model


# ---------------------------------------------------------------- train and eval


TRAIN_BAD = {
    "seeds-reversed": ["--seeds", "3-1"],
    "seeds-word": ["--seeds", "all"],
    "seeds-negative": ["--seeds", "-1"],
    "seeds-empty-item": ["--seeds", "0,,2"],
    "out-is-a-file": ["-o", "{tmp}/afile"],
    "out-under-a-file": ["-o", "{tmp}/afile/pool"],
    "out-read-only-place": ["-o", "/proc/colonverify-probe/pool"],
    "population-zero": ["--population", "0"],
    "population-word": ["--population", "all"],
    "device-unknown": ["--device", "tpu"],
}


@pytest.mark.parametrize("case", fast_and_slow(sorted(TRAIN_BAD), fast={"seeds-word", "out-is-a-file"}))
def test_train_bad_input_exits_2(tmp_path: Path, case: str) -> None:
    (tmp_path / "afile").write_text("x")
    args = [a.format(tmp=tmp_path) for a in TRAIN_BAD[case]]
    if "-o" not in args:
        args += ["-o", str(tmp_path / "pool")]
    proc = cli(["train", "--total-timesteps", "64", "--no-progress", *args], tmp_path / "home", tmp_path)
    assert_usage_error(proc, args[0])
    assert not (tmp_path / "pool").exists()
    assert_nothing_astray(tmp_path, home=tmp_path / "home")


EVAL_BAD = {
    "csv-is-a-directory": ["--csv", "{tmp}"],
    "csv-under-a-file": ["--csv", "{tmp}/afile/rows.csv"],
    "curves-is-a-directory": ["--curves", "{tmp}"],
}


@pytest.mark.parametrize("case", fast_and_slow(sorted(EVAL_BAD), fast={"csv-is-a-directory"}))
def test_eval_bad_output_exits_2_before_the_episodes(pool: Path, tmp_path: Path, case: str) -> None:
    (tmp_path / "afile").write_text("x")
    args = [a.format(tmp=tmp_path) for a in EVAL_BAD[case]]
    proc = cli(
        ["eval", str(pool), "--colon", "colon0", "--episodes", "1", *args], tmp_path / "home", tmp_path
    )
    assert_usage_error(proc, args[0])
    assert_nothing_astray(tmp_path, home=tmp_path / "home")


@pytest.mark.slow
def test_eval_csv_into_a_missing_folder(pool: Path, tmp_path: Path) -> None:
    out = tmp_path / "new" / "rows.csv"
    args = ["eval", str(pool / "g" / "safe.onnx"), "--colon", "colon0", "--episodes", "1", "--csv", str(out)]
    proc = cli(args, tmp_path / "home", tmp_path)
    assert_success(proc, (0,))
    assert out.read_text().startswith("model,path,group,algo,seed,colon")
    assert_nothing_astray(tmp_path, home=tmp_path / "home")
