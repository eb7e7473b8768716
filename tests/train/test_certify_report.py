"""What ``train --certify`` tells its user per seed (issue 26): certified, repair rounds, patches, in the
table and in --json; the certify phase on the progress display; the exact check's quick first pass."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.executor import Display
from colonverify.network import Affine, Network
from colonverify.train import certificate, seeds
from colonverify.train.certificate import exact_certificate
from colonverify.train.certify import CertifyConfig, certify_steps
from colonverify.train.config import TrainConfig
from colonverify.train.onnx_export import network_to_actor

runner = CliRunner()
PHASE_TIMES = ("exact_check", "repair", "repair_checks", "patch", "proof_check")
TINY = ["--total-timesteps", "256", "--eval-episodes", "2", "--workers", "1", "--no-progress"]


def test_train_certify_reports_each_seed_in_json_and_in_an_80_column_table(tmp_path):
    args = ["train", "--certify", "--seeds", "0-1", "--output", str(tmp_path), "--repair-rounds", "1", *TINY]
    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert [r["name"] for r in rows] == ["lppo_colon3_s000", "lppo_colon3_s001"]
    for row in rows:
        side = json.loads((tmp_path / f"{row['name']}.json").read_text())
        assert isinstance(row["certified"], bool) and row["certified"] == side["certified"]
        assert isinstance(row["repair_rounds"], int) and 0 <= row["repair_rounds"] <= 1
        assert isinstance(row["patches"], int) and row["patches"] == side["patches"]
        assert side["patched"] == (side["patches"] > 0)
        assert set(side["certify_times_s"]) == {*PHASE_TIMES}
    # the same seeds again (skipped: read from their sidecars), as a table piped at 80 columns
    table = runner.invoke(app, args, env={"COLUMNS": "80"})
    assert table.exit_code == 0, table.output
    lines = table.stdout.splitlines()
    assert all(len(line) <= 80 for line in lines), table.stdout
    for row in rows:
        assert any(row["name"] in line for line in lines), table.stdout
    shown = " ".join(table.stdout.split())
    assert "certified" in shown and "repair rounds" in shown and "patches" in shown and "…" not in shown
    wide = runner.invoke(app, args, env={"COLUMNS": "200"})  # wide enough: one line per seed
    assert [line.split()[-4:-1] for line in wide.stdout.splitlines() if "lppo_colon3_s0" in line] == [
        ["yes" if r["certified"] else "no", str(r["repair_rounds"]), str(r["patches"])] for r in rows
    ]


def test_train_without_certify_has_null_certify_fields_and_no_certify_columns(tmp_path):
    args = ["train", "--algo", "ppo", "--colon", "colon0", "--output", str(tmp_path), *TINY]
    result = runner.invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    (row,) = json.loads(result.stdout)
    assert {k: row[k] for k in ("certified", "repair_rounds", "patches", "certify_time_s")} == dict.fromkeys(
        ("certified", "repair_rounds", "patches", "certify_time_s")
    )
    table = runner.invoke(app, args, env={"COLUMNS": "80"})
    assert "ppo_colon0_s000" in table.stdout and "certified" not in table.stdout
    assert all(len(line) <= 80 for line in table.stdout.splitlines())


def _down_policy() -> Network:
    """16 -> 4 -> 5, always "down": violates theta_down everywhere."""
    b = np.zeros(5)
    b[2] = 1.0
    return Network((Affine(np.zeros((4, 16)), np.zeros(4)), Affine(np.zeros((5, 4)), b)))


def test_a_member_reports_its_certify_phases_and_its_patches(tmp_path):
    cc = CertifyConfig(repair_rounds=1, repair_steps=2, check_timeout=10)
    cfg = TrainConfig(colon="colon0", eval_episodes=2, certify=cc)
    actor = network_to_actor(_down_policy())
    result = SimpleNamespace(
        agent=SimpleNamespace(actor=actor), env_steps=0, wall_time_s=0.0, env_time_s=0.0, curve={},
        property_loss=None,
    )  # fmt: skip
    seen: list = []
    doc = seeds.finish_member(result, cfg, tmp_path, lambda *report: seen.append(report))
    name = seeds.pool_name(cfg.algo, cfg.colon, cfg.seed)
    total = certify_steps(cc) + 1
    assert seen[:2] == [
        (f"certifying {name}: exact check", 0, total, None),
        (f"certifying {name}: round 1/1", 1, total, None),
    ]
    evaluating = f"evaluating {name}"
    assert seen[-2:] == [(evaluating, total - 1, total, None), (evaluating, total, total, None)]
    assert {seeds.phase_member(channel) for channel, *_ in seen} == {name}
    # two Adam steps of 1e-3 cannot undo a lead of 1.0 for "down": the patch fallback proves it
    assert doc["repair_rounds"] == 1 and doc["certified"] and doc["patched"] and doc["patches"] >= 1
    assert (f"certifying {name}: patching", total - 2, total, None) in seen
    side = json.loads((tmp_path / f"{name}.json").read_text())
    assert seeds.SeedOutcome(cfg.seed, name, "trained", side).certification == {
        "certified": True,
        "repair_rounds": 1,
        "patches": doc["patches"],
    }


def test_an_old_sidecar_without_a_patch_count_still_reports_what_it_can():
    def outcome(**side):
        return seeds.SeedOutcome(0, "x", "skipped", side).certification

    assert outcome(certified=True, repair_rounds=0, patched=False) == {
        "certified": True, "repair_rounds": 0, "patches": 0,
    }  # fmt: skip
    assert outcome(certified=False, repair_rounds=8, patched=True)["patches"] is None
    assert outcome(success_rate=1.0) == dict.fromkeys(seeds.CERTIFY_FIELDS)


def test_the_phase_lines_are_transient_and_outside_the_overall_count():
    with Display("pool", total=10) as bar:
        phases = seeds._PhaseLines(bar)
        overall = bar.progress.tasks[0]
        phases.update("lppo_colon3_s000", 4, 10, {"ret": 1.0})  # a training channel: the Display's
        assert overall.completed == 4 and len(bar.progress.tasks) == 2
        phases.update("certifying lppo_colon3_s000: exact check", 0, 4)
        phases.update("certifying lppo_colon3_s000: round 1/2", 1, 4)
        descriptions = [t.description for t in bar.progress.tasks]
        assert descriptions[-1] == "  certifying lppo_colon3_s000: round 1/2" and len(descriptions) == 3
        assert overall.completed == 4
        phases.update("evaluating lppo_colon3_s000", 4, 4)  # done: the line goes
        assert len(bar.progress.tasks) == 2
        phases.update("certifying lppo_colon3_s001: exact check", 0, 4)
        phases.end(["lppo_colon3_s001"])  # its job ended (e.g. failed): gone, and late reports ignored
        phases.update("evaluating lppo_colon3_s001", 3, 4)
        assert len(bar.progress.tasks) == 2 and overall.completed == 4
    disabled = seeds._PhaseLines(Display("pool", total=10, enabled=False))
    disabled.update("certifying lppo_colon3_s000: exact check", 0, 4)  # --no-progress: nothing
    assert disabled.tasks == {}


def test_the_quick_first_pass_skips_the_full_timeout_only_on_a_violated_policy(monkeypatch):
    props = [SimpleNamespace(name=n) for n in ("a", "b", "c")]
    calls: list = []
    U, S, T = ("unsat", "unsat"), ("sat", "sat"), "timeout"  # (within the quick pass, within the timeout)

    def fake(verdicts):
        def entry(model, prop, timeout):
            calls.append((prop.name, timeout))
            status = verdicts[prop.name][timeout == 30]
            return certificate.CertificateEntry(prop.name, "", status, "auto", None, None, 0.0, None, None)

        return entry

    # b is violated: the hard c is not given the full timeout (the policy is not certified anyway)
    monkeypatch.setattr(certificate, "_certificate_entry", fake({"a": U, "b": S, "c": (T, "unsat")}))
    cert = exact_certificate(None, props, 30, quick=2)
    assert [c.status for c in cert.entries] == ["unsat", "sat", "timeout"] and all(t == 2 for _, t in calls)
    # nothing violated: what the first pass left undecided gets the whole timeout, and is proved
    calls.clear()
    monkeypatch.setattr(certificate, "_certificate_entry", fake({"a": U, "b": U, "c": (T, "unsat")}))
    cert = exact_certificate(None, props, 30, quick=2)
    assert [c.status for c in cert.entries] == ["unsat"] * 3 and calls[-1] == ("c", 30) and len(calls) == 4
    calls.clear()
    exact_certificate(None, props, 30)  # no quick pass: every property at the whole timeout, once
    assert calls == [("a", 30), ("b", 30), ("c", 30)]
