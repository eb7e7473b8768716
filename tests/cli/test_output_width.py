"""Human output at 80 columns and piped (issue 26): nothing cut, every line fits, numbers rounded honestly."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from decimal import Decimal
from pathlib import Path

import pytest
from inprocess import run_main

from colonverify.cli._output import Column, common_prefix_labels, model_names, print_table
from colonverify.numbers import percent_ceil, percent_floor
from colonverify.properties import load_properties
from colonverify.verify.count import format_rate

ROOT = Path(__file__).resolve().parents[2]
POOL8 = ROOT / "models" / "pool8"


def run_piped(*args: str, cwd: Path = ROOT, columns: int = 80) -> subprocess.CompletedProcess:
    """``colonverify ARGS`` with stdout not a terminal (as a pipe) and ``COLUMNS`` set (in this process)."""
    return run_main(args, cwd=cwd, env={"COLUMNS": str(columns)})


def assert_fits(text: str, width: int = 80) -> None:
    for line in text.splitlines():
        assert len(line) <= width, f"line over {width} columns:\n{line}\n---\n{text}"
        assert line == line.rstrip(), f"trailing blanks (padding) in a log line:\n{line!r}"
    assert "…" not in text, text


def test_a_table_too_wide_becomes_blocks_never_cut() -> None:
    from rich.console import Console

    columns = [Column("model", key=True), Column("a long header"), Column("value", justify="right")]
    rows = [["pool/lppo_cert/lppo_colon3_s001.onnx", "x" * 30, "1.000"], ["b.onnx", "y", "2.000"]]
    wide = Console(width=120, record=True, file=open(os.devnull, "w"))
    print_table(wide, "title", columns, rows)
    text = wide.export_text()
    assert len(text.splitlines()) == 5  # title, header, rule, two rows: one line each
    narrow = Console(width=40, record=True, file=open(os.devnull, "w"))
    print_table(narrow, "title", columns, rows)
    text = narrow.export_text()
    assert_fits(text, 40)
    assert "pool/lppo_cert/lppo_colon3_s001.onnx" in text and "x" * 30 in text  # whole, on one line
    assert "value 1.000" in text and "value 2.000" in text


def test_short_labels_keep_columns_apart() -> None:
    assert common_prefix_labels(["theta_up", "theta_down"]) == (["up", "down"], "theta_")
    assert common_prefix_labels(["prop_1", "prop_10"]) == (["1", "10"], "prop_")
    assert common_prefix_labels(["a_x", "a_x"])[1] == ""  # stripping would make two columns alike
    assert common_prefix_labels(["theta_up"]) == (["theta_up"], "")
    names, root = model_names(["models/pool8/lppo/a.onnx", "models/pool8/ppo/a.onnx"])
    assert (names, root) == (["lppo/a.onnx", "ppo/a.onnx"], "models/pool8/")


@pytest.mark.parametrize(
    ("value", "low", "high"),
    [(0.99971, "99.971%", "99.971%"), (0.00002, "0.002%", "0.002%"), (0.183, "18.3%", "18.3%"),
     (0.0999, "9.9%", "10.0%"), (0.0, "0%", "0%"), (1.0, "100%", "100%"),
     (0.9999999, "99.99999%", "99.99999%")],
)  # fmt: skip
def test_percentages_round_towards_the_truth(value: float, low: str, high: str) -> None:
    assert percent_floor(value) == low and percent_ceil(value) == high
    exact = Decimal(repr(value)) * 100
    assert Decimal(percent_floor(value)[:-1]) <= exact <= Decimal(percent_ceil(value)[:-1])


def test_a_holds_share_below_one_is_never_shown_as_100_percent() -> None:
    rate = {
        "method": "exact-split",
        "violated": 0.0,
        "holds": 0.99971,
        "undecided": 0.00029,
        "complete": False,
    }
    text = format_rate(rate, ", ")
    assert "holds ≥ 99.971%" in text and "100" not in text


def test_a_folder_of_properties_comes_in_the_papers_order() -> None:
    names = [p.name for _, p in load_properties([ROOT / "properties"])]
    assert names == ["theta_up", "theta_down", "theta_left", "theta_right"]


def test_natural_order_for_other_properties(tmp_path: Path) -> None:
    for name in ("prop_10", "prop_2", "prop_1"):
        (tmp_path / f"{name}.toml").write_text(
            (ROOT / "properties" / "theta_up.toml").read_text().replace("theta_up", name)
        )
        text = (tmp_path / f"{name}.toml").read_text()
        # distinct content, so the folder reader keeps all three
        (tmp_path / f"{name}.toml").write_text(
            re.sub(r"0\.6\b", str(0.5 + int(name[5:]) / 100), text, count=1)
        )
    assert [p.name for _, p in load_properties([tmp_path])] == ["prop_1", "prop_2", "prop_10"]


@pytest.fixture(scope="module")
def pool8(tmp_path_factory) -> Path:
    pool = tmp_path_factory.mktemp("pool") / "pool8"
    shutil.copytree(POOL8, pool, ignore=shutil.ignore_patterns(".colonverify"))
    return pool


def test_select_at_80_columns_piped_names_every_model_and_property(pool8: Path) -> None:
    grid8 = str(ROOT / "properties" / "grid8")
    proc = run_piped("select", str(pool8), "--no-progress", "--workers", "0", "-p", grid8)
    assert proc.returncode == 0, proc.stderr
    assert_fits(proc.stdout)
    for model in pool8.rglob("*.onnx"):
        assert str(model.relative_to(pool8)) in proc.stdout  # whole, so no two rows read alike
    header = next(line for line in proc.stdout.splitlines() if line.startswith("group"))
    assert header.split()[1:5] == ["up", "down", "left", "right"]  # the paper's order, not alphabetical
    assert "column X is property theta_X" in proc.stdout


def test_check_at_80_columns_shows_the_counterexample_as_its_image() -> None:
    model = ROOT / "models" / "pool" / "lppo" / "lppo_colon3_s001.onnx"
    proc = run_piped("check", str(model), "-p", str(ROOT / "properties" / "theta_up.vnnlib"), "--count",
                     "--count-timeout", "0.5")  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    assert_fits(proc.stdout)
    grid = [line for line in proc.stdout.splitlines() if re.fullmatch(r"  (\d\.\d\d ){3}\d\.\d\d", line)]
    assert len(grid) == 4  # 4 rows of 4 cells: never reflowed into 8 rows of 2
    assert "violation rate: violated ≥" in proc.stdout


def test_check_says_what_a_holds_rests_on() -> None:
    model = ROOT / "models" / "pool" / "lppo_cert" / "lppo_colon3_s000.onnx"
    proc = run_piped("check", str(model), "-p", str(ROOT / "properties" / "theta_left.vnnlib"))
    assert proc.returncode == 0, proc.stderr
    assert_fits(proc.stdout)
    assert re.search(r"theta_left holds: proof checked \(\w[\w-]* certificate, \d+ lea(f|ves)", proc.stdout)


def test_sim_tables_fit() -> None:
    proc = run_piped("sim", "bench", "--steps", "5", "--envs", "4")
    assert proc.returncode == 0, proc.stderr
    assert_fits(proc.stdout)
    assert re.search(r"steps_per_s +[\d,]+\n", proc.stdout)  # a rate of thousands: no false decimals


def test_a_positive_time_is_never_shown_as_zero() -> None:
    from colonverify.numbers import format_seconds

    shown = [format_seconds(s) for s in (0.0, 0.033, 0.0047, 2.54, 375.2)]
    assert shown == ["0", "0.033", "0.0047", "2.5", "375"]
    assert format_seconds(0.00001) == "<0.0001" and format_seconds(None) == "-"
