"""Conventions a newcomer expects from any command line: --version, --help."""

from __future__ import annotations

import json

from typer.testing import CliRunner

import colonverify
from colonverify.cli import app


def test_version_prints_the_package_version():
    res = CliRunner().invoke(app, ["--version"])
    assert res.exit_code == 0
    assert res.stdout.strip() == f"colonverify {colonverify.__version__}"


def test_check_takes_the_property_as_a_positional_argument_like_vnncomp():
    model = "models/pool/lppo/lppo_colon3_s000.onnx"
    pos = CliRunner().invoke(app, ["check", model, "properties/theta_down.vnnlib", "--json"])
    opt = CliRunner().invoke(app, ["check", model, "-p", "properties/theta_down.vnnlib", "--json"])
    assert pos.exit_code == opt.exit_code == 1  # theta_down is violated by this policy
    a, b = json.loads(pos.stdout), json.loads(opt.stdout)
    assert [r["property"] for r in a["results"]] == ["theta_down"]
    assert a["results"][0]["status"] == b["results"][0]["status"] == "sat"
    missing = CliRunner().invoke(app, ["check", model, "missing.vnnlib"])
    assert missing.exit_code == 2 and "missing.vnnlib" in missing.output
