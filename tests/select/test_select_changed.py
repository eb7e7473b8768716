"""A model file that changes during ``select`` or before ``--export-safe`` never gets a stale verdict.

The swap is made by a hook that runs after the driver hashed the pool and before any worker loads a model
(or after verification and before export), so there is no timing race.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
from pathlib import Path

import pytest
from pools import write_model
from typer.testing import CliRunner

import colonverify.select as select_mod
from colonverify.cli import app
from colonverify.errors import UsageError
from colonverify.properties import load_properties
from colonverify.select import discover, ranked_safe, run, select_pool
from colonverify.select.deploy import certificate, export_selected
from colonverify.verify import VerifyOptions

runner = CliRunner()
CHANGED = "model file changed during the run; run select again"


def sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def model_bytes(tmp_path: Path, name: str, seed: int, safe: bool) -> bytes:
    return write_model(tmp_path / "blobs", name, seed, safe=safe).read_bytes()


def stored_shas(store: Path) -> list[tuple[str, str]]:
    with sqlite3.connect(store) as conn:
        return conn.execute("SELECT model_sha256, status FROM results").fetchall()


def select_json(pool: Path, store: Path, workers: int) -> tuple[int, dict, str]:
    args = ["select", str(pool), "--json", "--workers", str(workers), "--store", str(store)]
    result = runner.invoke(app, args)
    assert result.exit_code in (0, 1), result.output
    return result.exit_code, json.loads(result.stdout), result.stderr


@pytest.mark.parametrize("workers", [0, pytest.param(1, marks=pytest.mark.slow)], ids=["inline", "process"])
def test_model_swapped_during_select_gets_no_stale_verdict(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, workers: int
) -> None:
    monkeypatch.setattr(run, "_MODELS", {})  # inline workers share this process's cache with earlier tests
    unsafe, safe = model_bytes(tmp_path, "unsafe", 0, False), model_bytes(tmp_path, "safe", 10, True)
    model = tmp_path / "pool" / "g" / "m.onnx"
    model.parent.mkdir(parents=True)
    model.write_bytes(unsafe)
    # a second, untouched (unsafe) model: a pool whose every model is broken is bad input (exit 2)
    other = sha(write_model(model.parent, "other", 1, safe=False).read_bytes())
    store = tmp_path / "results.sqlite"
    original = select_mod.run_tasks

    def swap_then_run(*args, **kwargs):  # the driver has hashed the unsafe bytes; no worker has loaded yet
        model.write_bytes(safe)
        return original(*args, **kwargs)

    def mine(doc: dict) -> dict:
        return next(m for m in doc["models"] if m["path"] == str(model))

    monkeypatch.setattr(select_mod, "run_tasks", swap_then_run)
    code, doc, err = select_json(model.parent.parent, store, workers)
    monkeypatch.undo()
    assert code == 1 and doc["selected"] == []
    m = mine(doc)
    assert not m["safe"] and m["sha256"] == sha(unsafe) and m["broken"]
    assert all(r["status"] == "error" and r["reason"].endswith(CHANGED) for r in m["results"])
    assert CHANGED in err and "warning: " in err and "error: " not in err
    # nothing under the hash the driver computed; the safe bytes' verdicts only under their own hash
    rows = [row for row in stored_shas(store) if row[0] != other]
    assert rows and all(row == (sha(safe), "unsat") for row in rows)

    code, doc, _ = select_json(model.parent.parent, store, workers)  # the file now holds the safe bytes
    assert code == 0 and mine(doc)["sha256"] == sha(safe)
    assert (doc["run"]["reused"], doc["run"]["verified"]) == (8, 0)

    model.write_bytes(unsafe)  # swapped back: the old hash must not find the safe verdict
    code, doc, _ = select_json(model.parent.parent, store, workers)
    assert code == 1 and doc["run"]["verified"] == 4
    assert mine(doc)["violated"] == ["theta_up", "theta_right"]


def test_worker_cache_is_keyed_by_the_bytes_verified(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(run, "_MODELS", {})
    unsafe, safe = model_bytes(tmp_path, "unsafe", 0, False), model_bytes(tmp_path, "safe", 10, True)
    (prop,) = [p for _, p in load_properties(None) if p.name == "theta_up"]
    options = VerifyOptions(method="milp", timeout=30.0)
    path = tmp_path / "m.onnx"
    path.write_bytes(safe)  # the driver hashed the unsafe bytes, the file now holds the safe ones
    answer = run.verify_task(str(path), sha(unsafe), prop, options)
    assert answer.model_sha256 == sha(safe) and answer.verdict.status.value == "unsat"
    assert sha(unsafe) not in run._MODELS
    other = tmp_path / "other.onnx"
    other.write_bytes(unsafe)
    answer = run.verify_task(str(other), sha(unsafe), prop, options)
    assert answer.model_sha256 == sha(unsafe) and answer.verdict.status.value == "sat"
    # the Ray worker hashes the bytes it was sent, not the name it was given
    answer = run._ray_verify(str(other), safe, prop, options)
    assert answer.model_sha256 == sha(safe) and answer.verdict.status.value == "unsat"


def test_export_records_the_verified_hash_and_refuses_a_changed_file(tiny_pool: Path, tmp_path: Path) -> None:
    props = load_properties(None)
    options = VerifyOptions(timeout=30.0)
    results = select_pool(discover(tiny_pool), props, options, workers=0)
    best = ranked_safe(results)
    model = tiny_pool / "lppo" / "lppo_s1.onnx"
    verified = model.read_bytes()
    (m,) = [m for m in best if m.model.path == model]
    model.write_bytes(model_bytes(tmp_path, "unsafe", 0, False))
    cert = certificate(m, props, options)
    assert cert["sha256"] == sha(verified)  # not a re-hash of the file as it is now
    assert all({"margin_lower", "margin_upper", "rounding_bound"} <= p.keys() for p in cert["properties"])
    out = tmp_path / "deploy"
    with pytest.raises(UsageError, match=r"lppo_s1\.onnx: the file changed after it was verified"):
        export_selected(out, best, props, options)
    assert not out.exists()  # refused before anything is written
    model.write_bytes(verified)
    export_selected(out, best, props, options)
    assert (out / "lppo__lppo_s1.onnx").read_bytes() == verified
    cert = json.loads((out / "lppo__lppo_s1.certificate.json").read_text())
    assert cert["sha256"] == sha(verified)


def test_export_of_a_changed_file_exits_2(
    tiny_pool: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    model = tiny_pool / "lppo" / "lppo_s1.onnx"
    unsafe = model_bytes(tmp_path, "unsafe", 0, False)
    original = select_mod.select_pool

    def verify_then_swap(*args, **kwargs):
        results = original(*args, **kwargs)
        model.write_bytes(unsafe)
        return results

    monkeypatch.setattr(select_mod, "select_pool", verify_then_swap)
    out = tmp_path / "deploy"
    result = runner.invoke(app, ["select", str(tiny_pool), "--workers", "0", "--export-safe", str(out)])
    assert result.exit_code == 2, result.output
    assert result.stderr.startswith("error: ") and len(result.stderr.strip().splitlines()) == 1
    assert "lppo_s1.onnx: the file changed after it was verified" in result.stderr
    assert not out.exists()


def test_a_pickled_module_in_a_pool_gets_no_verdict_only_the_export_fix(tmp_path: Path) -> None:
    """Issue 25 case 5: a pickled module's computation lives in its Python class, not in the stored
    bytes, so no verdict about it is ever stored or reused; select names the fix instead."""
    import torch

    pool = tmp_path / "pool"
    pool.mkdir()
    write_model(pool, "safe", 1, safe=True)
    module = torch.nn.Sequential(torch.nn.Linear(16, 8), torch.nn.ReLU(), torch.nn.Linear(8, 5))
    torch.save(module, pool / "pickled.pt")
    result = runner.invoke(app, ["select", str(pool), "--json", "--workers", "0"])
    doc = json.loads(result.stdout)
    rows = {m["path"].rsplit("/", 1)[-1]: m for m in doc["models"]}
    pickled = rows["pickled.pt"]
    assert not pickled["safe"]
    assert all(r["status"] == "error" and "colonverify export" in r["reason"] for r in pickled["results"])
    store = pool / ".colonverify" / "results.sqlite"
    assert all(status != "error" for _, status in stored_shas(store))  # errors are never stored
    assert len(stored_shas(store)) == 4  # the ONNX model's four verdicts only


def test_another_runtime_gets_no_stored_verdict(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A verdict is about the arithmetic of the installed onnxruntime/torch (and its translation was replayed
    on them): after an upgrade of either, select verifies again instead of reusing the stored answer."""
    import colonverify.select.store as store_mod

    monkeypatch.setattr(run, "_MODELS", {})
    write_model(tmp_path / "pool" / "g", "m", 0, safe=True)
    store = tmp_path / "results.sqlite"
    _, doc, _ = select_json(tmp_path / "pool", store, 0)
    assert doc["run"]["verified"] == 4
    _, doc, _ = select_json(tmp_path / "pool", store, 0)
    assert (doc["run"]["reused"], doc["run"]["verified"]) == (4, 0)
    assert "onnxruntime " in store_mod.runtime_versions() and "torch " in store_mod.runtime_versions()
    monkeypatch.setattr(store_mod, "runtime_versions", lambda: "onnxruntime 0.0.1 torch 0.0.1")
    _, doc, _ = select_json(tmp_path / "pool", store, 0)
    assert (doc["run"]["reused"], doc["run"]["verified"]) == (0, 4)


def test_the_same_bytes_under_another_format_are_another_model(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A proved ``a.onnx`` copied to ``b.pt`` is not a TorchScript file: ``check b.pt`` refuses it, and select
    neither shares a.onnx's verdict with it (by content or from the store) nor selects it."""
    monkeypatch.setattr(run, "_MODELS", {})
    pool = tmp_path / "pool" / "g"
    data = write_model(pool, "a", 0, safe=True).read_bytes()
    (pool / "b.pt").write_bytes(data)
    store = tmp_path / "results.sqlite"
    for _ in range(2):  # a fresh store, then the store of the first run
        code, doc, _ = select_json(tmp_path / "pool", store, 0)
        by_name = {Path(m["path"]).name: m for m in doc["models"]}
        assert by_name["a.onnx"]["safe"] and not by_name["b.pt"]["safe"]
        assert all(r["status"] == "error" for r in by_name["b.pt"]["results"])
        assert [Path(p).name for p in doc["selected"]] == ["a.onnx"]


def test_a_stored_holds_is_reused_only_once_its_certificate_passes_the_checker_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A hand-edited store row (a violated pair turned into holds with another pair's verdict and certificate)
    does not make a model safe: the certificate is checked on the model before the holds is reused."""
    monkeypatch.setattr(run, "_MODELS", {})
    pool = tmp_path / "pool" / "g"
    write_model(pool, "m", 0, safe=False)
    store = tmp_path / "results.sqlite"
    code, doc, _ = select_json(tmp_path / "pool", store, 0)
    assert code == 1 and doc["selected"] == []
    with sqlite3.connect(store) as conn:
        verdict, cert = conn.execute(
            "SELECT verdict_json, certificate FROM results WHERE status='unsat'"
        ).fetchone()
        assert cert  # every stored holds keeps its certificate
        conn.execute(
            "UPDATE results SET status='unsat', verdict_json=?, certificate=? WHERE status='sat'",
            (verdict, cert),
        )
    code, doc, _ = select_json(tmp_path / "pool", store, 0)
    assert code == 1 and doc["selected"] == []
    assert doc["run"]["verified"] == 2 and doc["run"]["reused"] == 2  # the forged rows verified again
    _, doc, _ = select_json(tmp_path / "pool", store, 0)
    assert (doc["run"]["verified"], doc["run"]["reused"]) == (0, 4)  # the honest rows: re-checked, reused
