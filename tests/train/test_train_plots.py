"""``colonverify eval`` pictures through the CLI (--eval-plot, --curves; its old name --plot is gone) and the
learning-curve rules: every group over its own range, a warning for what is not drawn."""

from __future__ import annotations

import re
import shutil

import pytest
from pictures import assert_png
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.pool_figures import group_series, plot_curves

runner = CliRunner()
TINY = ["--total-timesteps", "256", "--eval-episodes", "2", "--workers", "1", "--no-progress"]
EVAL = ["--colon", "colon0,colon1", "--episodes", "1"]


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    root = tmp_path_factory.mktemp("pool")
    for algo in ("ppo", "lppo"):
        out = str(root / algo)
        result = runner.invoke(app, ["train", "--algo", algo, "--colon", "colon0", "--output", out, *TINY])
        assert result.exit_code == 0, result.output
    return root


def test_eval_plot_draws_the_evaluation_and_curves_the_learning_curves(pool, tmp_path) -> None:
    ev, curves = tmp_path / "eval.png", tmp_path / "curves.png"
    args = ["eval", str(pool), *EVAL, "--eval-plot", str(ev), "--curves", str(curves)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert_png(ev) and assert_png(curves)
    assert f"wrote {ev}" in result.stdout and f"wrote {curves}" in result.stdout
    # 256 steps are one short rollout: no episode ends, so the figure says it draws no line
    warnings = [line for line in result.stderr.splitlines() if line.startswith("warning: --curves")]
    assert any("no episode finished during training" in line for line in warnings), result.stderr


@pytest.mark.slow
def test_plot_the_old_name_of_curves_is_refused(pool, tmp_path) -> None:
    png = tmp_path / "old.png"
    result = runner.invoke(app, ["eval", str(pool), *EVAL, "--plot", str(png)])
    assert result.exit_code == 2 and "No such option: --plot" in result.stderr
    assert not png.exists()


def test_a_model_without_a_curve_is_a_warning_and_a_note(pool, tmp_path) -> None:
    mixed = tmp_path / "mixed"
    shutil.copytree(pool / "ppo", mixed)
    shutil.copy(pool / "lppo" / "lppo_colon0_s000.onnx", mixed / "bare.onnx")  # no sidecar
    png = tmp_path / "curves.png"
    result = runner.invoke(app, ["eval", str(mixed), *EVAL, "--curves", str(png)])
    assert result.exit_code == 0, result.output
    note = "1 model(s) without a learning curve, not drawn: bare.onnx"
    assert f"warning: --curves {png}: {note}" in result.stderr


def test_help_lists_eval_plot_and_curves_but_not_the_old_name() -> None:
    help_text = runner.invoke(app, ["eval", "--help"], env={"COLUMNS": "200"}).stdout
    assert "--eval-plot" in help_text and "--curves" in help_text
    assert not re.search(r"--plot\b", help_text)


def _doc(algo: str, returns: list) -> dict:
    steps = [4096 * (i + 1) for i in range(len(returns))]
    curve = {"env_steps": steps, "return": returns, "cost": returns}
    return {"name": f"{algo}_x", "algo": algo, "curve": curve}


@pytest.mark.slow
def test_a_group_whose_curve_starts_late_keeps_its_own_range(tmp_path) -> None:
    late = [None] * 10 + [1.0, 2.0, 3.0]
    x, mean, std = group_series([_doc("lppo", late), _doc("lppo", [None] * 11 + [4.0, 5.0])], "return")
    assert x.tolist() == [4096 * 11, 4096 * 12, 4096 * 13] and mean.tolist() == [1.0, 3.0, 4.0]
    notes = plot_curves([_doc("ppo", [1.0] * 13), _doc("lppo", late)], tmp_path / "c.png")
    assert notes == [] and assert_png(tmp_path / "c.png")
    assert group_series([_doc("lppo", [None, None])], "cost")[0].size == 0
