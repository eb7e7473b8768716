"""Conventions a newcomer expects from any command line: --version, --help that names values, not types."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import pytest
from typer.testing import CliRunner

import colonverify
from colonverify.cli import app

runner = CliRunner()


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


def test_check_shows_a_colon_counterexample_as_the_4x4_image():
    res = CliRunner().invoke(
        app,
        ["check", "models/pool/lppo/lppo_colon3_s000.onnx", "properties/theta_down.vnnlib"],
        env={"COLUMNS": "160"},
    )
    assert res.exit_code == 1
    rows = [line for line in res.stdout.splitlines() if line.count("0.") >= 4]
    assert (
        "picks down at" in res.stdout and len(rows) >= 4
    )  # four rows of four cells, the bright bottom row too


def test_check_shows_an_8x8_policy_counterexample_as_the_8x8_image():
    res = CliRunner().invoke(
        app,
        ["check", "models/pool8/ppo/ppo_colon3_s000.onnx", "properties/grid8/theta_up.vnnlib"],
        env={"COLUMNS": "160"},
    )
    assert res.exit_code == 1 and "picks up at" in res.stdout
    rows = [line for line in res.stdout.splitlines() if line.count("0.") >= 8 or line.count("1.0") >= 8]
    assert len(rows) >= 8  # eight rows of eight cells, the bright top row first


def test_check_names_no_action_for_a_network_that_is_not_a_colon_policy(tmp_path):
    import numpy as np

    from colonverify.loaders.onnx import save_onnx
    from colonverify.network import Affine, Network

    net = Network((Affine(np.eye(5), np.zeros(5)), Affine(np.eye(5), np.zeros(5))))  # y = relu(x)
    save_onnx(net, tmp_path / "n.onnx")
    prop = tmp_path / "p.vnnlib"
    decls = "\n".join(f"(declare-const X_{i} Real)" for i in range(5)) + "\n"
    decls += "\n".join(f"(declare-const Y_{i} Real)" for i in range(5)) + "\n"
    box = "\n".join(f"(assert (>= X_{i} 0.0))\n(assert (<= X_{i} 1.0))" for i in range(5))
    prop.write_text(decls + box + "\n(assert (>= Y_1 0.5))\n")
    res = CliRunner().invoke(app, ["check", str(tmp_path / "n.onnx"), str(prop)], env={"COLUMNS": "200"})
    assert res.exit_code == 1, res.output
    assert "picks" not in res.stdout and "x=[" in res.stdout and "y=[" in res.stdout


def test_engine_names_come_from_one_registry(monkeypatch):
    """``Method``, ``--method``'s help and its error, and ``verify``'s dispatch all read ``ENGINES``."""
    import typer.main

    from colonverify.engines import ENGINES, METHODS, method_help
    from colonverify.verify import Method, engine

    assert [m.value for m in Method] == list(METHODS) == ["auto", *ENGINES]
    commands = typer.main.get_command(app).commands  # type: ignore[attr-defined]
    for command in ("check", "select"):
        (option,) = [p for p in commands[command].params if p.name == "method"]
        assert option.help == method_help() and all(f"{name} (" in option.help for name in METHODS)
    bad = runner.invoke(app, ["check", "models/pool/lppo/lppo_colon3_s000.onnx", "--method", "beta"])
    assert bad.exit_code == 2 and ", ".join(METHODS) in bad.output
    for name, info in ENGINES.items():
        assert callable(engine(name)) and info.entry.endswith(engine(name).__name__)


def _help(*command: str) -> str:
    res = CliRunner().invoke(app, [*command, "--help"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    return res.stdout


COMMANDS = [(), ("check",), ("check-proof",), ("export",), ("select",), ("repair",), ("train",), ("eval",)]
COMMANDS += [("sim",)]
COMMANDS += [("sim", "run"), ("sim", "bench"), ("sim", "render")]


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c) or "colonverify")
def test_help_names_values_like_a_command_line_not_like_python_types(command):
    text = _help(*command)
    for typer_ism in ("<bool>", "<str>", "<int", "<float", "<path>", "<list", "range>", "[x>=", "{"):
        assert typer_ism not in text, f"{' '.join(command)} --help shows {typer_ism!r}"
    assert re.search(r"--help\s+Show this message", text)  # a flag is followed by its help, no value


@pytest.mark.slow
def test_check_help_through_the_console_entry_point():
    """The real process: flags without a value, MODEL in the usage line, one error line for --json=true."""
    env = {**os.environ, "COLUMNS": "200"}
    run = [sys.executable, "-m", "colonverify"]
    helped = subprocess.run([*run, "check", "--help"], capture_output=True, text=True, env=env, timeout=60)
    assert helped.returncode == 0, helped.stderr
    usage = next(line for line in helped.stdout.splitlines() if "Usage:" in line)
    assert "check [OPTIONS] MODEL [PROPERTY]..." in usage
    assert re.search(r"--json\s+Print", helped.stdout) and "<bool>" not in helped.stdout
    assert re.search(r"--timeout\s+SECONDS\s", helped.stdout)
    assert re.search(r"--method\s+NAME\s", helped.stdout)
    valued = subprocess.run(
        [*run, "check", "m.onnx", "--json=true"], capture_output=True, text=True, timeout=60
    )
    assert valued.returncode == 2 and valued.stdout == ""
    assert valued.stderr.splitlines() == ["error: Option '--json' does not take a value."]
    version = subprocess.run([*run, "--version"], capture_output=True, text=True, timeout=60)
    assert version.returncode == 0 and version.stdout == f"colonverify {colonverify.__version__}\n"


def test_help_wraps_paragraphs_for_the_terminal_not_at_source_line_breaks():
    text = _help()
    line = next(line for line in text.splitlines() if "repair" in line and "Repair a policy" in line)
    assert "best attempt written and marked unverified" in line  # one line at 200 columns


@pytest.mark.parametrize("command", [("sim", "run"), ("sim", "render"), ("eval",), ("train",), ("repair",)])
def test_every_command_that_runs_in_a_colon_calls_the_option_colon(command):
    text = _help(*command)
    assert re.search(r"--colon\s+COLON\s", text) and "--colons" not in text


@pytest.mark.parametrize(
    "args",
    [
        ["sim", "run"],
        ["sim", "render"],
        ["sim", "bench"],
        ["train", "-o", "{tmp}/p"],
        ["repair", "models/pool/lppo/lppo_colon3_s000.onnx", "-o", "{tmp}/r.onnx"],
    ],
    ids=lambda a: " ".join(a[:2]),
)
def test_a_command_that_runs_in_one_colon_says_so_for_a_list(args, tmp_path):
    res = runner.invoke(app, [a.format(tmp=tmp_path) for a in args] + ["--colon", "colon0,colon1"])
    assert res.exit_code == 2 and res.stdout == ""
    assert res.stderr.splitlines() == [
        "error: --colon takes one colon here, got 'colon0,colon1' (eval runs several)"
    ]
    assert list(tmp_path.iterdir()) == []


def test_a_share_is_never_shown_as_a_round_number_it_is_not() -> None:
    """0.99971 of the way to the colon's end is not 1.000 (the end reached); a positive count is not 0."""
    from colonverify.numbers import fixed

    assert fixed(0.99971, 3, share=True) == "0.999"
    assert fixed(1.0, 3, share=True) == "1.000"
    assert fixed(0.0004, 3) == "<0.001" and fixed(0.0, 3) == "0.000"
    assert fixed(12.34, 1) == "12.3"
