"""The one typed (model, property) row: JSON round trips losslessly, through the store too (issue 27)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from colonverify import VerifyOptions, load_model, verify
from colonverify.properties import load_properties
from colonverify.select.store import Store, StoreKey
from colonverify.verify.pair import PairResult
from colonverify.verify.verdict import Status, Verdict

ROOT = Path(__file__).resolve().parents[2]
MODELS = {
    "violated": ROOT / "models" / "pool" / "lppo" / "lppo_colon3_s001.onnx",
    "holds": ROOT / "models" / "pool" / "lppo_cert" / "lppo_colon3_s000.onnx",
}


@pytest.fixture(scope="module")
def verdicts() -> list[Verdict]:
    props = [p for _, p in load_properties(None) if p.name in ("theta_left", "theta_right")]
    found = []
    for path in MODELS.values():
        model = load_model(path)
        found += [verify(model, p, VerifyOptions(method="split", timeout=30)) for p in props]
    assert {v.status for v in found} == {Status.SAT, Status.UNSAT}
    return found


def test_a_verdict_reads_back_what_it_wrote(verdicts: list[Verdict]) -> None:
    for v in verdicts:
        doc = v.to_json()
        back = Verdict.from_json(json.loads(json.dumps(doc)))
        assert back.to_json() == doc
        assert back.status is v.status and back.certificate is None  # the certificate is not JSON
        if v.status is Status.UNSAT:
            assert doc["proof"]["checked"] and back.checked is not None and back.proof_engine
        else:
            assert back.counterexample is not None and (back.counterexample.x == v.counterexample.x).all()


def test_a_pair_row_round_trips_with_its_measured_rate(verdicts: list[Verdict]) -> None:
    rate = {"method": "exact-split", "violated": 0.0, "holds": 0.5, "undecided": 0.5, "complete": False}
    for v in verdicts:
        row = PairResult("theta_up", "properties/theta_up.vnnlib", v.detached(), rate)
        doc = json.loads(json.dumps(row.to_json()))
        assert PairResult.from_json(doc).to_json() == doc and doc["violation_rate"] == rate


def test_an_error_row_is_made_by_its_constructor() -> None:
    row = PairResult.error("theta_up", None, "auto", "m.onnx: cannot read model file")
    assert row.is_error and not row.undecided and row.status is Status.ERROR
    assert row.rate is None  # an error has no rate
    doc = row.to_json()
    assert doc["status"] == "error" and doc["reason"].startswith("m.onnx")
    assert PairResult.from_json(doc).to_json() == doc


def test_the_store_keeps_the_typed_verdict(tmp_path: Path, verdicts: list[Verdict]) -> None:
    with Store(tmp_path / "results.sqlite") as store:
        for i, v in enumerate(verdicts):
            key = StoreKey(f"sha{i}", "fp", "split", "1", "{}")
            assert store.put(key, 30.0, v)
            back = store.lookup(key, 30.0)
            assert isinstance(back, Verdict) and back.to_json() == v.detached().to_json()
        error = Verdict(Status.ERROR, "split", 0.0, reason="failed")
        assert not store.put(StoreKey("e", "fp", "split", "1", "{}"), 30.0, error)  # errors are never stored


def test_a_stored_holds_without_an_accepted_proof_is_not_reused(
    tmp_path: Path, verdicts: list[Verdict]
) -> None:
    """A row edited to 'unsat' (or written by another tool) is verified again: a holds stands only with a
    checked proof."""
    proved = next(v for v in verdicts if v.status is Status.UNSAT and v.checked is not None)
    bare = replace(proved, checked=None, certificate=None)
    with Store(tmp_path / "results.sqlite", warn=lambda message: None) as store:
        key = StoreKey("sha", "fp", "split", "1", "{}")
        assert store.put(key, 30.0, bare)
        assert store.lookup(key, 30.0) is None
        assert store.put(key, 30.0, proved)
        assert store.lookup(key, 30.0) is not None
