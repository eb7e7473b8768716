"""``select --report`` pictures: counterexample heatmaps as valid PNGs, the cap said in words, the
forbidden action named, the largest margins first."""

from __future__ import annotations

import pytest
from pictures import assert_png
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.properties import default_property_paths, load_property
from colonverify.select import report

runner = CliRunner()


def test_report_draws_the_largest_margins_and_says_how_many_it_leaves_out(tiny_pool, tmp_path, monkeypatch):
    monkeypatch.setattr(report, "MAX_ADVERSARIAL", 2)
    out = tmp_path / "rep"
    result = runner.invoke(app, ["select", str(tiny_pool), "--workers", "0", "--report", str(out)])
    assert result.exit_code == 0, result.output
    page = (out / "report.html").read_text()
    # tiny_pool's two PPO models violate 6 (model, property) pairs
    assert "Showing 2 of 6 counterexamples (the 2 with the largest margin; all are in" in page
    assert_png(out / "adversarial_0.png") and assert_png(out / "adversarial_1.png")
    assert not (out / "adversarial_2.png").exists()
    assert_png(out / "violations.png")


def test_forbidden_actions_are_named_only_when_the_property_is_a_forbidden_action() -> None:
    by_name = {p.stem: load_property(p) for p in default_property_paths()}
    assert report.forbidden_actions(by_name["theta_down"]) == ["down"]
    assert report.forbidden_actions(by_name["theta_left"]) == ["left"]


def test_counterexample_cases_put_the_largest_margin_first() -> None:
    from types import SimpleNamespace

    from colonverify.verify.pair import PairResult

    def result(margin: float | None) -> PairResult:
        doc = {"status": "sat", "method": "split", "counterexample": {"input": [0.0], "output": [0.0]}}
        return PairResult.from_json({**doc, "property": "p", "margin_lower": margin})

    model = SimpleNamespace(violated=[result(0.5), result(None), result(3.0), result(1.0)])
    margins = [r.verdict.margin_lower for _, r in report.counterexample_cases([model])]
    assert margins == [3.0, 1.0, 0.5, None]


@pytest.mark.parametrize("n_outputs, label", [(5, "up"), (3, "a1")])
def test_action_labels_use_the_colon_names_only_for_five_outputs(n_outputs: int, label: str) -> None:
    assert report.action_label(1, n_outputs) == label
