"""``select --report`` keeps the evidence (issue 26): a certified margin of -0.00048 is shown with significant
digits (never ``-0.000``, never a rounded-away 0), and a model file is named one way in titles and tables."""

from __future__ import annotations

import html
import re

import pytest
from pools import make_tiny_pool, write_model
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.select import report

runner = CliRunner()
MARGINS = {"theta_up": -0.0008161269185373854, "theta_down": -0.00048283817884620106}


@pytest.fixture(scope="module")
def report_page(tmp_path_factory: pytest.TempPathFactory) -> str:
    """The report of a tiny pool with a certified policy (written once for the tests of this module)."""
    tmp_path = tmp_path_factory.mktemp("report")
    tiny_pool = make_tiny_pool(tmp_path)
    write_model(
        tiny_pool / "lppo_cert",
        "lppo_s0",
        13,
        safe=True,
        sidecar={
            "algo": "lppo",
            "config": {"certify": {"margin": 0.1}},
            "certified": True,
            "certificate": [
                {"property": p, "status": "unsat", "margin_upper": m} for p, m in MARGINS.items()
            ],
            "success_rate": 1.0,
            "mean_contacts": 1.0,
            "normalized_distance": 1.0,
        },
    )
    out = tmp_path / "rep"
    with pytest.MonkeyPatch.context() as monkeypatch:
        monkeypatch.chdir(tmp_path)  # the tables name models from here: pool/ppo/..., relative: ppo/...
        result = runner.invoke(app, ["select", str(tiny_pool), "--workers", "0", "--report", str(out)])
    assert result.exit_code == 0, result.output
    return (out / "report.html").read_text()


def _cells(page: str) -> list[str]:
    return [html.unescape(c) for c in re.findall(r"<td>(.*?)</td>", page)]


def test_certified_margins_keep_their_significant_digits(report_page: str) -> None:
    cells = _cells(report_page)
    assert "-0.000483" in cells and "-0.000816" in cells
    assert not [c for c in cells if re.fullmatch(r"-0(\.0*)?", c)], "a negative zero"
    assert not re.search(r"-0\.0+(?![0-9])", report_page), "a margin rounded to -0"


def test_titles_and_tables_name_a_model_file_the_same_way(report_page: str) -> None:
    cells = set(_cells(report_page))
    named = [
        html.unescape(c).split(": ")[0] for c in re.findall(r"<figcaption>(.*?)</figcaption>", report_page)
    ]
    models = [n for n in named if n.endswith(".onnx")]
    assert models, "the report has counterexample figures"
    for name in models:
        assert name in cells, f"{name} is named otherwise in the tables"
        assert name.startswith("pool/"), name  # as typed from the current folder, like the tables


@pytest.mark.parametrize(
    "value, shown",
    [(-0.00048283817884620106, "-0.000483"), (0.0312, "0.0312"), (-0.0, "0"), (1.5e-7, "0.000000150"),
     (12.345, "12.3")],
)  # fmt: skip
def test_significant_never_rounds_a_nonzero_to_zero(value: float, shown: str) -> None:
    assert report.significant(value) == shown


def test_a_report_folder_keeps_no_figure_of_an_earlier_run_and_none_of_the_user_s_files_go(tmp_path) -> None:
    """select --report DIR twice: the second pool has no violation, so no counterexample figure may be left
    from the first; a file the report does not write stays."""
    out = tmp_path / "rep"
    unsafe, safe = tmp_path / "u" / "g", tmp_path / "s" / "g"
    write_model(unsafe, "m", 0, safe=False)
    write_model(safe, "m", 10, safe=True)
    args = ["--workers", "0", "--no-progress", "--report", str(out)]
    runner.invoke(app, ["select", str(unsafe.parent), "--store", str(tmp_path / "a.sqlite"), *args])
    assert list(out.glob("adversarial_*.png"))
    (out / "notes.txt").write_text("mine")
    result = runner.invoke(app, ["select", str(safe.parent), "--store", str(tmp_path / "b.sqlite"), *args])
    assert result.exit_code == 0, result.output
    assert not list(out.glob("adversarial_*.png")) and (out / "report.html").is_file()
    assert (out / "notes.txt").read_text() == "mine"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".rep.")]  # no staging folder left
