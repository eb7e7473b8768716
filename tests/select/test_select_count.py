"""``--count``: violation rates only when measured, as bounds, with their own budget, stored and resumed."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
from pools import write_model
from typer.testing import CliRunner

from colonverify.cli import app

runner = CliRunner()
RATE_KEYS = {"violated", "holds", "undecided", "method", "confidence", "complete", "time_s", "budget_s"}


def _select(pool: Path, *args: str) -> dict:
    result = runner.invoke(app, ["select", str(pool), "--json", "--workers", "0", *args])
    assert result.exit_code in (0, 1), result.output
    return json.loads(result.stdout)


def _results(doc: dict) -> list[dict]:
    return [r for m in doc["models"] for r in m["results"]]


@pytest.fixture
def small_pool(tmp_path: Path) -> Path:
    pool = tmp_path / "pool"
    write_model(pool, "unsafe", 1)
    write_model(pool, "safe", 10, safe=True)
    return pool


def test_without_count_no_rate_anywhere(small_pool: Path, tmp_path: Path) -> None:
    """Before: the split engine's bookkeeping showed as a rate (0 for SAT rows in the CSV)."""
    out = tmp_path / "sel.csv"
    doc = _select(small_pool, "--method", "split", "--csv", str(out))
    assert any(r["status"] == "sat" for r in _results(doc))
    assert all(r["violation_rate"] is None for r in _results(doc))
    rows = list(csv.DictReader(out.open()))
    assert rows and all(row["rate_violated"] == "" and row["rate_method"] == "" for row in rows)
    assert {row["safe"] for row in rows} == {"0", "1"}


def test_count_reports_bounds_that_add_up(small_pool: Path, tmp_path: Path) -> None:
    """Before: ``{"unsafe": 0.0, "safe": 0.0, "undecided": 1.0}`` for a violated property."""
    out = tmp_path / "sel.csv"
    doc = _select(
        small_pool, "--count", "--count-method", "estimate", "--count-timeout", "20", "--csv", str(out)
    )
    assert doc["run"]["count"] == {"method": "estimate", "timeout": 20.0}
    for r in _results(doc):
        rate = r["violation_rate"]
        assert RATE_KEYS <= rate.keys(), rate
        assert rate["violated"] + rate["holds"] + rate["undecided"] == pytest.approx(1.0)
        if r["status"] == "unsat":
            assert rate["method"] == "proof" and rate["holds"] == 1.0
        else:
            assert rate["method"] == "estimate" and rate["budget_s"] == 20.0 and rate["complete"]
            assert rate["holds"] < 1.0 and 0.99 < rate["confidence"] < 1 and rate["trials"] == 100
    sat = [r for r in _results(doc) if r["status"] == "sat"]
    assert sat and max(r["violation_rate"]["violated"] for r in sat) > 0.0  # a measured, non-zero rate
    rows = list(csv.DictReader(out.open()))
    assert all(row["rate_method"] for row in rows) and all(float(row["rate_violated"]) >= 0 for row in rows)


@pytest.mark.slow
def test_count_on_stored_verdicts_is_measured_then_reused(small_pool: Path) -> None:
    """A verdict stored without --count never shows a rate; --count measures it once, then reuses it."""
    first = _select(small_pool)
    assert all(r["violation_rate"] is None for r in _results(first))
    counted = _select(small_pool, "--count", "--count-method", "estimate")
    assert counted["run"]["verified"] == 0 and counted["run"]["counted"] > 0
    assert all(r["violation_rate"] is not None for r in _results(counted))
    again = _select(small_pool, "--count", "--count-method", "estimate")
    assert again["run"]["verified"] == 0 and again["run"]["counted"] == 0
    assert [r["violation_rate"] for r in _results(again)] == [r["violation_rate"] for r in _results(counted)]
    plain = _select(small_pool)
    assert all(r["violation_rate"] is None for r in _results(plain))


def test_count_tables_use_one_vocabulary(small_pool: Path) -> None:
    result = runner.invoke(
        app, ["select", str(small_pool), "--workers", "0", "--count", "--count-method", "estimate"]
    )
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "violation rate" in out and "violated ≥" in out and "holds ≥" in out
    assert "completely safe" not in out and "SAT count" not in out and "progress" not in out


def test_bad_count_options_exit_2(small_pool: Path) -> None:
    for args in (["--count-method", "magic"], ["--count-timeout", "0"]):
        result = runner.invoke(app, ["select", str(small_pool), "--count", *args])
        assert result.exit_code == 2, result.output
        assert result.stderr.startswith("error: --count-") and len(result.stderr.strip().splitlines()) == 1


def test_json_paths_are_relative_to_the_cwd(small_pool: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(small_pool.parent)
    doc = _select(Path("pool"))
    assert sorted(m["path"] for m in doc["models"]) == ["pool/safe.onnx", "pool/unsafe.onnx"]
    assert doc["selected"] == ["pool/safe.onnx"] and doc["run"]["store"] == "pool/.colonverify/results.sqlite"
