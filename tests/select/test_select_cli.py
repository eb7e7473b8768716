"""``colonverify select`` via CliRunner: JSON shape, Table II, bad inputs, store reuse and invalidation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from pools import write_model
from typer.testing import CliRunner

from colonverify.cli import app

runner = CliRunner()
PROPS = ["theta_up", "theta_down", "theta_left", "theta_right"]


def select(*args: str) -> tuple[int, dict]:
    result = runner.invoke(app, ["select", *args, "--json", "--workers", "0"])
    assert result.exit_code in (0, 1), result.output
    return result.exit_code, json.loads(result.stdout)


def strip_times(obj: dict) -> dict:
    out = {k: v for k, v in obj.items() if k not in ("time_s", "stats")}
    if out.get("proof"):  # the checker's seconds vary too
        out["proof"] = {k: v for k, v in out["proof"].items() if k != "check_s"}
    return out


def test_json_table_and_ranking(tiny_pool: Path) -> None:
    code, doc = select(str(tiny_pool))
    assert code == 0
    assert doc["properties"] == PROPS
    assert doc["table"] == {
        "extra": {**dict.fromkeys(PROPS, 0), "safe": 1, "undecided": 0, "errors": 0, "total": 1},
        "lppo": {**dict.fromkeys(PROPS, 0), "safe": 2, "undecided": 0, "errors": 0, "total": 2},
        "ppo": {
            "theta_up": 2,
            "theta_down": 1,
            "theta_left": 1,
            "theta_right": 2,
            "safe": 0,
            "undecided": 0,
            "errors": 0,
            "total": 2,
        },
    }
    # success 0.95 for both L-PPO models, then fewer contacts first; no sidecar ranks last
    assert [Path(p).name for p in doc["selected"]] == ["lppo_s1.onnx", "lppo_s0.onnx", "nosidecar.onnx"]
    by_name = {Path(m["path"]).name: m for m in doc["models"]}
    assert by_name["ppo_s0.onnx"]["violated"] == ["theta_up", "theta_right"]
    assert by_name["ppo_s0.onnx"]["metrics"]["mean_contacts"] == 10.0
    assert by_name["nosidecar.onnx"]["metrics"] == {} and by_name["nosidecar.onnx"]["safe"]
    assert doc["run"]["pairs"] == 20 and doc["run"]["verified"] == 20 and doc["run"]["reused"] == 0


@pytest.mark.slow
def test_results_are_check_json_objects(tiny_pool: Path) -> None:
    model = tiny_pool / "ppo" / "ppo_s0.onnx"
    _, doc = select(str(tiny_pool), "--method", "milp")
    check = json.loads(runner.invoke(app, ["check", str(model), "--method", "milp", "--json"]).stdout)
    mine = next(m for m in doc["models"] if m["path"] == str(model))["results"]
    assert [strip_times(r) for r in mine] == [strip_times(r) for r in check["results"]]


@pytest.mark.slow
def test_store_reuse_invalidation_and_rebuild(tiny_pool: Path) -> None:
    _, first = select(str(tiny_pool))
    assert (tiny_pool / ".colonverify" / "results.sqlite").is_file()
    _, warm = select(str(tiny_pool))
    assert (warm["run"]["reused"], warm["run"]["verified"]) == (20, 0)
    assert [m["safe"] for m in warm["models"]] == [m["safe"] for m in first["models"]]
    assert [strip_times(r) for m in warm["models"] for r in m["results"]] == [
        strip_times(r) for m in first["models"] for r in m["results"]
    ]
    # changing a model file invalidates exactly its four rows: the unsafe ppo_s1 becomes safe
    write_model(tiny_pool / "ppo", "ppo_s1", 99, safe=True)
    _, changed = select(str(tiny_pool))
    assert (changed["run"]["reused"], changed["run"]["verified"]) == (16, 4)
    assert changed["table"]["ppo"]["safe"] == 1
    _, rebuilt = select(str(tiny_pool), "--rebuild")
    assert rebuilt["run"]["verified"] == 20
    # identical files are verified once
    (tiny_pool / "copy").mkdir()
    (tiny_pool / "copy" / "twin.onnx").write_bytes((tiny_pool / "ppo" / "ppo_s0.onnx").read_bytes())
    _, twin = select(str(tiny_pool), "--store", str(tiny_pool / "other.sqlite"))
    assert twin["run"]["stored"] == 20 and twin["run"]["verified"] == 24


def test_bad_model_is_reported_and_the_rest_verified(tiny_pool: Path) -> None:
    (tiny_pool / "ppo" / "broken.onnx").write_bytes(b"not an onnx file")
    (tiny_pool / "ppo" / "empty.pt").write_bytes(b"")
    result = runner.invoke(app, ["select", str(tiny_pool), "--json", "--workers", "0"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    bad = [m for m in doc["models"] if Path(m["path"]).name in ("broken.onnx", "empty.pt")]
    assert len(bad) == 2
    for m in bad:
        assert not m["safe"] and all(r["status"] == "error" and r["reason"] for r in m["results"])
    assert doc["table"]["ppo"]["errors"] == 2 and doc["table"]["ppo"]["undecided"] == 0
    assert doc["table"]["ppo"]["total"] == 4 and len(doc["selected"]) == 3
    # not fatal: one warning line per broken model, no error line, exit 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("warning: ") for line in lines)
    assert "broken.onnx" in result.stderr
    # errors are not stored: a re-run tries the broken files again, the rest comes from the store
    _, again = select(str(tiny_pool))
    assert again["run"]["reused"] == 20 and again["run"]["verified"] == 8


@pytest.mark.parametrize("make", ["missing", "empty", "no_models", "not_a_model"])
def test_bad_pool_exits_2(tmp_path: Path, make: str) -> None:
    pool = tmp_path / "pool"
    if make == "empty":
        pool.mkdir()
    elif make == "no_models":
        pool.mkdir()
        (pool / "notes.txt").write_text("x")
        (pool / "a.json").write_text("{}")
    elif make == "not_a_model":
        pool = tmp_path / "notes.txt"
        pool.write_text("x")
    result = runner.invoke(app, ["select", str(pool)])
    assert result.exit_code == 2
    assert result.stderr.startswith("error: ") and len(result.stderr.strip().splitlines()) == 1


def test_bad_options_exit_2(tiny_pool: Path) -> None:
    assert runner.invoke(app, ["select", str(tiny_pool), "--method", "magic"]).exit_code == 2
    assert runner.invoke(app, ["select", str(tiny_pool), "--executor", "slurm"]).exit_code == 2
    assert runner.invoke(app, ["select", str(tiny_pool), "--address", "x:1"]).exit_code == 2


def test_no_safe_model_exits_1(tmp_path: Path) -> None:
    write_model(tmp_path / "pool", "bad", 1)
    result = runner.invoke(app, ["select", str(tmp_path / "pool"), "--workers", "0"])
    assert result.exit_code == 1
    assert "no safe model" in result.stdout


def test_terminal_tables_csv_report_export(
    tiny_pool: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # paths are shown relative to the cwd
    out = tmp_path / "out"
    result = runner.invoke(
        app,
        [
            "select",
            str(tiny_pool),
            "--workers",
            "0",
            "--top",
            "2",
            "--csv",
            str(out / "sel.csv"),
            "--report",
            str(out / "report"),
            "--export-safe",
            str(out / "deploy"),
        ],
    )
    assert result.exit_code == 0, result.output
    assert "Table II" in result.stdout and "models in pool/" in result.stdout
    assert "lppo/lppo_s1.onnx" in result.stdout
    assert "completely safe" not in result.stdout and "progress" not in result.stdout
    rows = (out / "sel.csv").read_text().splitlines()
    assert rows[0].startswith("model,group,property,status") and len(rows) == 21
    page = (out / "report" / "report.html").read_text()
    assert "Table II" in page and "Table I" in page and page.count("data:image/png;base64,") >= 2
    assert "Counterexamples" in page
    deployed = sorted(p.name for p in (out / "deploy").iterdir())
    proofs = [f"lppo__lppo_s{i}.theta_{n}.cert.npz" for i in (0, 1) for n in ("down", "left", "right", "up")]
    assert deployed == sorted([
        "lppo__lppo_s0.certificate.json",
        "lppo__lppo_s0.json",
        "lppo__lppo_s0.onnx",
        "lppo__lppo_s1.certificate.json",
        "lppo__lppo_s1.json",
        "lppo__lppo_s1.onnx",
        "selection.json",
        *proofs,
    ])  # fmt: skip
    cert = json.loads((out / "deploy" / "lppo__lppo_s1.certificate.json").read_text())
    assert cert["safe"] is True and len(cert["properties"]) == 4
    assert all(p["status"] == "unsat" and len(p["fingerprint"]) == 64 for p in cert["properties"])
    assert {p["proof_file"] for p in cert["properties"]} == {f for f in proofs if "_s1." in f}
    # a reviewer re-checks a shipped proof with the checker alone
    source = next(p["source"] for p in cert["properties"] if p["name"] == "theta_up")
    again = runner.invoke(
        app, ["check-proof", str(out / "deploy" / "lppo__lppo_s1.theta_up.cert.npz"),
              str(out / "deploy" / "lppo__lppo_s1.onnx"), source],
    )  # fmt: skip
    assert again.exit_code == 0 and again.stdout.startswith("accepted"), again.output
    assert json.loads((out / "deploy" / "selection.json").read_text())["selected"][0] == "lppo__lppo_s1.onnx"


def test_two_local_workers(tiny_pool: Path) -> None:
    result = runner.invoke(app, ["select", str(tiny_pool), "--json", "--workers", "2", "--rebuild"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.stdout)
    assert doc["run"]["verified"] == 20 and len(doc["selected"]) == 3
