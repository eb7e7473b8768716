"""The outputs of select, check, train, eval, repair, the store and the report on the shipped pool, pinned.

A redesign (issue 27) must not change what a user gets: each case runs a real command and compares what
it wrote with ``tests/golden/data/<case>.*``. Times, temporary paths and the package version are taken
out (they change run to run); every other value is kept, floats to 6 significant digits. A deliberate
change of output goes in its own commit with its golden update: ``COLONVERIFY_UPDATE_GOLDEN=1 python -m
pytest -q -m '' tests/golden`` rewrites the files, and ``git diff tests/golden/data`` shows what changed.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sqlite3
import subprocess
import sys
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(__file__).resolve().parent / "data"
UPDATE = os.environ.get("COLONVERIFY_UPDATE_GOLDEN") == "1"

TIME_KEY = re.compile(r"(^|_)(time|times|seconds|wall|s|sps)$|_s$|_per_s$|^created_at$|^version$|^elapsed")
"""JSON keys whose values are durations, clocks or the version: dropped before comparing."""

TIME_TEXT = re.compile(r"\b\d+(\.\d+)?(e-?\d+)?( ?s\b|s\)| seconds)|<0\.0001 s")
"""Durations in human output (``0.031 s``, ``in 2.5 s``): replaced by ``<t>``."""


STAMP = re.compile(r"\d{4}-\d\d-\d\d[ T]\d\d:\d\d(:\d\d)?|colonverify \d+\.\d+\.\d+\S*")
"""A date and time, or the package version, in a text: replaced by ``<stamp>``."""


def _paths(text: str, tmp: str) -> str:
    """``text`` with the run's folder and the checkout named ``<tmp>`` and ``<root>``."""
    return text.replace(tmp, "<tmp>").replace(str(ROOT), "<root>")


def _normal(value: Any, tmp: str) -> Any:
    """``value`` with times dropped, temporary paths named ``<tmp>`` and floats at 6 significant digits."""
    if isinstance(value, dict):
        return {k: _normal(v, tmp) for k, v in value.items() if not TIME_KEY.search(k)}
    if isinstance(value, list):
        return [_normal(v, tmp) for v in value]
    if isinstance(value, float):
        return float(f"{value:.6g}")
    if isinstance(value, str):
        return _paths(value, tmp)
    return value


def _text(text: str, tmp: str) -> str:
    """Human output without times, stamps and paths; runs of blanks as two (a time moves the columns)."""
    text = STAMP.sub("<stamp>", TIME_TEXT.sub("<t>", _paths(text, tmp)))
    return re.sub("─+", "─", re.sub(" {2,}", "  ", text))  # a time's width moves the columns


def _compare(case: str, got: str) -> None:
    path = DATA / case
    if UPDATE or not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(got)
        if not UPDATE:
            pytest.fail(f"{path} did not exist: written now; commit it")
        return
    assert got == path.read_text(), f"{case} changed; if deliberate, regenerate (module docstring)"


def _run(args: list[str], cwd: Path, columns: int = 80) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": str(columns), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-m", "colonverify", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert "Traceback" not in proc.stderr, proc.stderr
    return proc


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """A folder with copies of the shipped pools (no store) and links to the properties."""
    tmp = tmp_path_factory.mktemp("golden")
    for name in ("pool", "pool8"):
        shutil.copytree(
            ROOT / "models" / name, tmp / "models" / name, ignore=shutil.ignore_patterns(".colonverify")
        )
    (tmp / "properties").symlink_to(ROOT / "properties")
    return tmp


def _json_case(case: str, args: list[str], work: Path, codes: tuple[int, ...] = (0, 1)) -> dict:
    proc = _run(args, work)
    assert proc.returncode in codes, proc.stderr
    doc = json.loads(proc.stdout)
    _compare(case + ".json", json.dumps(_normal(doc, str(work)), indent=1, sort_keys=True) + "\n")
    return doc


def test_select_pool8(work: Path) -> None:
    """The fast guard: select's JSON and its 80-column text on the 8x8 pool, then what the store holds."""
    _json_case("select_pool8", ["select", "models/pool8", "--json", "--workers", "0"], work)
    proc = _run(["select", "models/pool8", "--workers", "0", "--no-progress"], work)
    assert proc.returncode == 0, proc.stderr
    _compare("select_pool8.txt", _text(proc.stdout, str(work)))
    with sqlite3.connect(work / "models" / "pool8" / ".colonverify" / "results.sqlite") as db:
        rows = db.execute(
            "SELECT model_path, property_name, engine, status, margin FROM results "
            "ORDER BY model_path, property_name"
        ).fetchall()
    table = [
        [_normal(c, str(work)) if not isinstance(c, float) else float(f"{c:.6g}") for c in r] for r in rows
    ]
    _compare("store_pool8.json", json.dumps(table, indent=0) + "\n")


def test_check_one_violated_and_one_safe_model(work: Path) -> None:
    for case, model in (
        ("check_lppo_s001", "lppo/lppo_colon3_s001"),
        ("check_cert_s000", "lppo_cert/lppo_colon3_s000"),
    ):
        _json_case(case, ["check", f"models/pool/{model}.onnx", "--json"], work)
        proc = _run(["check", f"models/pool/{model}.onnx", "--no-progress"], work)
        _compare(case + ".txt", _text(proc.stdout, str(work)))


@pytest.mark.slow
def test_select_shipped_pool_with_report(work: Path) -> None:
    args = ["select", "models/pool", "--workers", "0", "--no-progress", "--report", "out/report"]
    proc = _run([*args, "--csv", "out/pairs.csv"], work)
    assert proc.returncode == 0, proc.stderr
    _compare("select_pool.txt", _text(proc.stdout, str(work)))
    csv = (work / "out" / "pairs.csv").read_text().splitlines()
    head, rows = csv[0].split(","), [r.split(",") for r in csv[1:]]
    keep = [i for i, h in enumerate(head) if h != "time_s"]
    _compare("select_pool.csv", "\n".join(",".join(r[i] for i in keep) for r in [head, *rows]) + "\n")
    _compare(
        "report_pool.txt", _text(_html_text((work / "out" / "report" / "report.html").read_text()), str(work))
    )


@pytest.mark.slow
def test_eval_train_repair(work: Path) -> None:
    _json_case(
        "eval_pool8", ["eval", "models/pool8", "--episodes", "1", "--colon", "colon3", "--json"], work, (0,)
    )
    train = ["train", "--seeds", "0", "--total-timesteps", "256", "--eval-episodes", "1", "--workers", "1"]
    _json_case("train_tiny", [*train, "-o", "out/train", "--json"], work, (0,))
    side = json.loads((work / "out" / "train" / "lppo_colon3_s000.json").read_text())
    _compare("train_tiny_sidecar.json", json.dumps(_normal(side, str(work)), indent=1, sort_keys=True) + "\n")
    repair = ["repair", "models/pool/lppo/lppo_colon3_s003.onnx", "-o", "out/rep.onnx", "--rounds", "1"]
    _json_case("repair_s003", [*repair, "--episodes", "2", "--json"], work)


class _Text(HTMLParser):
    """The visible text of an HTML page, one element's text per line (scripts, styles and images left out)."""

    def __init__(self) -> None:
        super().__init__()
        self.lines: list[str] = []
        self.skip = 0

    def handle_starttag(self, tag: str, attrs: list) -> None:
        self.skip += tag in ("script", "style")

    def handle_endtag(self, tag: str) -> None:
        self.skip -= tag in ("script", "style")

    def handle_data(self, data: str) -> None:
        if not self.skip and data.strip():
            self.lines.append(" ".join(data.split()))


def _html_text(html: str) -> str:
    parser = _Text()
    parser.feed(html)
    return "\n".join(parser.lines) + "\n"
