"""Feedback while training, through the CLI: live return / cost / success / lambda per update on stderr,
the learning curve CSV, and a re-run with another config as a ``warning:`` line (exit 0)."""

from __future__ import annotations

import csv
import re

import pytest
from typer.testing import CliRunner

from colonverify.cli import app

runner = CliRunner()
BASE = ["train", "--algo", "lppo", "--colon", "colon0", "--total-timesteps", "8192", "--eval-episodes", "3"]
LIVE = re.compile(r"^(?P<channel>\S+(?: \(.*\))?) +(?P<pct>\d+)%  ret \S+  cost \S+  succ \S+  λ \S+$")


def _live_lines(stderr: str) -> list[re.Match]:
    return [m for m in map(LIVE.match, stderr.splitlines()) if m]


def test_live_metrics_are_shown_per_update_off_a_terminal_and_the_curve_csv_has_success(tmp_path) -> None:
    out = tmp_path / "p"
    result = runner.invoke(app, [*BASE, "--seeds", "0", "--workers", "1", "--output", str(out)])
    assert result.exit_code == 0, result.output
    lines = _live_lines(result.stderr)
    # 2 updates of 32 tips x 128 steps: the first report and the last (at most one line per update)
    assert [(m["channel"], m["pct"]) for m in lines] == [
        ("lppo_colon0_s000", "50"),
        ("lppo_colon0_s000", "100"),
    ]
    last = lines[-1].group(0)
    assert re.search(r"ret -?\d+\.\d+  cost \d+(\.\d+)?  succ [01]\.\d\d  λ \d+\.\d+", last), last
    with open(out / "lppo_colon0_s000.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2 and {"return", "cost", "success", "lambda"} <= set(rows[0])
    assert 0.0 <= float(rows[-1]["success"]) <= 1.0


@pytest.mark.slow
def test_no_progress_means_no_live_lines(tmp_path) -> None:
    result = runner.invoke(
        app, [*BASE, "--seeds", "0", "--workers", "1", "--no-progress", "--output", str(tmp_path)]
    )
    assert result.exit_code == 0, result.output
    assert not _live_lines(result.stderr) and result.stderr == ""


@pytest.mark.slow
def test_a_rerun_with_another_config_is_a_warning_line_and_exit_0(tmp_path) -> None:
    out = str(tmp_path / "p")
    first = runner.invoke(app, [*BASE, "--seeds", "0", "--workers", "1", "--no-progress", "--output", out])
    assert first.exit_code == 0, first.output
    again = runner.invoke(
        app, [*BASE, "--seeds", "0", "--workers", "1", "--no-progress", "--cost-limit", "30", "--output", out]
    )
    assert again.exit_code == 0, again.output
    lines = again.stderr.strip().splitlines()
    assert lines == [
        "warning: lppo_colon0_s000 exists with a different config; kept as is (--force retrains it)"
    ]


@pytest.mark.slow  # two spawned workers import torch: seconds on a loaded machine
def test_live_metrics_reach_the_driver_from_worker_processes(tmp_path) -> None:
    args = [*BASE, "--seeds", "0-1", "--workers", "2", "--population", "1", "--output", str(tmp_path)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    channels = {m["channel"] for m in _live_lines(result.stderr) if m["pct"] == "100"}
    assert channels == {"lppo_colon0_s000", "lppo_colon0_s001"}


def test_a_population_shows_one_channel_with_the_mean_over_its_members(tmp_path) -> None:
    args = [*BASE, "--seeds", "0-1", "--workers", "1", "--population", "2", "--output", str(tmp_path)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    channels = {m["channel"] for m in _live_lines(result.stderr)}
    assert channels == {"lppo_colon0_s000..s001 (2 seeds, mean)"}
