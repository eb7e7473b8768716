"""``colonverify eval`` on a pool with plain and certified L-PPO (issue 26): one notion of a model's group
(``select``'s ``group_of``) in the rows, the CSV, the summary, the figures and the report's Table I;
unambiguous model names; one model's numbers without a spread over models; an 80-column piped table."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from colonverify import pool_figures as plots
from colonverify.cli import app
from colonverify.pool import discover
from colonverify.select.tables import read_eval_csv, table_one

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "models" / "pool"
runner = CliRunner()
EVAL = ["--colon", "colon0", "--episodes", "1"]


@pytest.fixture(scope="module")
def mixed_pool(tmp_path_factory) -> Path:
    """pool/lppo and pool/lppo_cert: a plain and a certified L-PPO policy of the same file name."""
    root = tmp_path_factory.mktemp("mixed") / "pool"
    for folder in ("lppo", "lppo_cert"):
        (root / folder).mkdir(parents=True)
        for suffix in (".onnx", ".json"):
            shutil.copy(SHIPPED / folder / f"lppo_colon3_s000{suffix}", root / folder)
    return root


@pytest.fixture(scope="module")
def mixed_rows(mixed_pool, tmp_path_factory) -> tuple[list[dict], Path]:
    out = tmp_path_factory.mktemp("eval") / "rows.csv"
    result = runner.invoke(app, ["eval", str(mixed_pool), *EVAL, "--json", "--csv", str(out)])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout), out


def test_eval_rows_carry_selects_group_and_unambiguous_names(mixed_pool, mixed_rows) -> None:
    rows, csv_path = mixed_rows
    by_model = {r["model"]: r for r in rows}
    assert set(by_model) == {"lppo/lppo_colon3_s000.onnx", "lppo_cert/lppo_colon3_s000.onnx"}
    assert by_model["lppo/lppo_colon3_s000.onnx"]["group"] == "lppo"
    assert by_model["lppo_cert/lppo_colon3_s000.onnx"]["group"] == "lppo+certify"
    assert {r["algo"] for r in rows} == {"lppo"}  # the sidecar's algorithm is kept as it is
    # the very groups of select's Table II
    assert {m.rel: m.group for m in discover(mixed_pool)} == {r["model"]: r["group"] for r in rows}
    with open(csv_path, newline="") as fh:
        written = list(csv.DictReader(fh))
    assert {(r["model"], r["group"]) for r in written} == {(r["model"], r["group"]) for r in rows}


def test_report_table_one_separates_certified_lppo_old_csvs_included(mixed_rows, tmp_path) -> None:
    rows, csv_path = mixed_rows
    _, body, _ = table_one([], csv_path)
    assert sorted(row[0] for row in body) == ["lppo", "lppo+certify"]
    assert all(row[2] == 1 and "±" not in row[3] for row in body)  # one model each: no spread
    # a CSV written before rows had a group column: the group comes from the sidecar its path names
    old = tmp_path / "old.csv"
    with open(csv_path, newline="") as fh:
        lines = list(csv.DictReader(fh))
    fields = [k for k in lines[0] if k != "group"]
    with open(old, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(lines)
    assert sorted(r["group"] for r in read_eval_csv(old)) == ["lppo", "lppo+certify"]
    for line in lines:
        line["path"] = "gone/" + Path(line["path"]).name  # the models moved away: their algo
    with open(old, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(lines)
    assert [row[0] for row in table_one([], old)[1]] == ["lppo"]


def test_figures_draw_certified_lppo_as_its_own_group(mixed_pool, mixed_rows, tmp_path, monkeypatch) -> None:
    drawn: list = []
    monkeypatch.setattr(plots, "_save", lambda fig, out: drawn.append(fig))
    plots.plot_evaluation(mixed_rows[0], tmp_path / "e.png")
    labels = [t.get_text() for t in drawn[-1].legends[0].get_texts()]
    assert "L-PPO (n=1)" in labels and "L-PPO+certify (n=1)" in labels
    docs = [{"name": m.rel, **m.sidecar, "group": m.group} for m in discover(mixed_pool)]
    plots.plot_curves(docs, tmp_path / "c.png")
    labels = [t.get_text() for t in drawn[-1].axes[0].get_legend().get_texts()]
    assert labels == ["L-PPO (n=1)", "L-PPO+certify (n=1)"]
    # without a group key (a caller that passes bare sidecars) the sidecar decides, by group_of
    plots.plot_curves([d | {"group": None} for d in docs], tmp_path / "c.png")
    assert [t.get_text() for t in drawn[-1].axes[0].get_legend().get_texts()] == labels


def test_eval_of_one_model_gives_its_numbers_without_a_spread_over_models(mixed_pool) -> None:
    model = mixed_pool / "lppo_cert" / "lppo_colon3_s000.onnx"
    result = runner.invoke(app, ["eval", str(model), *EVAL])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "lppo_colon3_s000" in out and "lppo+certify" in out
    assert "std" not in out and "±" not in out and "+-" not in out and "over models" not in out
    assert "1 episode per colon" in " ".join(out.split())  # the title may wrap at 80 columns


def test_eval_table_fits_80_columns_piped_and_uses_one_plus_minus(mixed_pool) -> None:
    result = runner.invoke(app, ["eval", str(mixed_pool), *EVAL], env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines and max(len(line) for line in lines) <= 80, result.stdout
    for name in ("lppo/lppo_colon3_s000.onnx", "lppo_cert/lppo_colon3_s000.onnx"):
        assert name in result.stdout  # whole, never cut or folded
    assert "±" in result.stdout and "+-" not in result.stdout  # the summary over the two groups' models
    assert not any(ch in result.stdout for ch in "│┃━┏…")  # no box edges, no ellipsis
