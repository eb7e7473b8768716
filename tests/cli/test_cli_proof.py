"""``check --certificate DIR`` writes a checked certificate per holds; ``check-proof`` re-checks one."""

from __future__ import annotations

import subprocess
from pathlib import Path

from inprocess import run_main

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "models" / "pool" / "lppo_cert" / "lppo_colon3_s002.onnx"
OTHER = ROOT / "models" / "pool" / "lppo_cert" / "lppo_colon3_s001.onnx"
PROPS = ROOT / "properties"


def _run(*args: str) -> subprocess.CompletedProcess:
    return run_main(args)


def test_certificates_are_written_and_rechecked(tmp_path):
    out = _run("check", str(MODEL), "--certificate", str(tmp_path / "certs"), "--json")
    assert out.returncode == 0, out.stderr
    certs = sorted(p.name for p in (tmp_path / "certs").iterdir())
    assert certs == [f"theta_{n}.cert.npz" for n in ("down", "left", "right", "up")]
    cert = tmp_path / "certs" / "theta_down.cert.npz"
    ok = _run("check-proof", str(cert), str(MODEL), str(PROPS / "theta_down.vnnlib"))
    assert ok.returncode == 0 and ok.stdout.startswith("accepted: theta_down holds"), ok.stdout + ok.stderr
    other_prop = _run("check-proof", str(cert), str(MODEL), str(PROPS / "theta_up.vnnlib"))
    assert other_prop.returncode == 1 and "another property" in other_prop.stdout
    other_net = _run("check-proof", str(cert), str(OTHER), str(PROPS / "theta_down.vnnlib"))
    assert other_net.returncode == 1 and "another network" in other_net.stdout


def test_a_file_that_is_no_certificate_is_bad_input(tmp_path):
    for data in (b"hello", (ROOT / "README.md").read_bytes()[:400]):
        bad = tmp_path / "bad.npz"
        bad.write_bytes(data)
        out = _run("check-proof", str(bad), str(MODEL), str(PROPS / "theta_down.vnnlib"))
        assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
        assert str(bad) in out.stderr and "not a certificate file" in out.stderr
    out = _run("check", str(MODEL), "--certificate", str(MODEL))
    assert out.returncode == 2 and "--certificate" in out.stderr
