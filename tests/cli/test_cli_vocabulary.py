"""One vocabulary across the commands: help text shown as written, value names, output spellings, aliases.

A user's second day (issue 26): Rich markup ate ``[cluster]`` from ``select --executor``'s help; values
were named ``SECONDS``, ``COUNT_TIMEOUT``, ``TOP``, ``REPORT`` or ``OUT`` depending on the option; the
output was ``--out`` in ``train`` / ``sim render`` but ``-o/--output`` elsewhere; ``repair --method``
meant patch/finetune while ``check --method`` is the engine; ``repair --timeout`` defaulted to 30 s per
property and ``check``'s to 60.
"""

from __future__ import annotations

import re

import pytest
import typer.main
from click import Context
from typer.testing import CliRunner

from colonverify.cli import app
from colonverify.cli._help import METAVARS

runner = CliRunner()
WIDE = {"COLUMNS": "3000"}  # every help line on one terminal line: the text can be searched whole


def _commands(cmd=None, path=()):
    cmd = cmd or typer.main.get_command(app)
    yield path, cmd
    for name, sub in getattr(cmd, "commands", {}).items():
        yield from _commands(sub, (*path, name))


COMMANDS = list(_commands())
IDS = [" ".join(path) or "colonverify" for path, _ in COMMANDS]


def _params(cmd):
    return cmd.get_params(Context(cmd))


def _help_text(path) -> str:
    res = runner.invoke(app, [*path, "--help"], env=WIDE)
    assert res.exit_code == 0, res.output
    return " ".join(res.stdout.replace("│", " ").split())


def _as_written(help_text: str) -> str:
    """What the author means the user to read: ``\\[`` is how a help string writes a literal ``[``."""
    return " ".join(help_text.replace("\\[", "[").split())


@pytest.mark.parametrize(("path", "cmd"), COMMANDS, ids=IDS)
def test_every_help_string_is_shown_as_written_no_bracket_eaten_as_markup(path, cmd):
    text = _help_text(path)
    for param in _params(cmd):
        if getattr(param, "hidden", False) or not getattr(param, "help", None):
            continue
        want = _as_written(param.help)
        assert want in text, f"{' '.join(path)} {param.opts[0]}: help shown differs from {want!r}"
        for bracket in re.findall(r"\[[^\]]*\]", want):
            assert bracket in text, f"{' '.join(path)} {param.opts[0]}: {bracket} vanished from --help"


def test_select_executor_help_names_the_extra_to_install():
    assert "ray (colonverify[cluster])" in _help_text(("select",))
    assert "ray (colonverify[cluster])" in _help_text(("train",))


@pytest.mark.parametrize(("path", "cmd"), COMMANDS, ids=IDS)
def test_every_option_taking_a_value_names_it_from_one_vocabulary(path, cmd):
    text = _help_text(path)
    for param in _params(cmd):
        if param.param_type_name != "option" or param.hidden or param.is_flag or param.count:
            continue
        where = f"{' '.join(path)} {param.opts[0]}"
        assert param.metavar in METAVARS, f"{where} shows {param.metavar!r}, not one of {sorted(METAVARS)}"
        longs = [o for o in param.opts if o.startswith("--")]
        shorts = [o for o in param.opts if not o.startswith("--")]
        shown = r"\s+".join(map(re.escape, [*longs, *shorts, param.metavar]))
        assert re.search(shown, text), f"{where}: {shown!r} not in its --help"


OUTPUT_COMMANDS = [("export",), ("repair",), ("train",), ("sim", "render")]


@pytest.mark.parametrize("path", OUTPUT_COMMANDS, ids=" ".join)
def test_the_output_of_every_command_is_spelled_o_output(path):
    cmd = dict(COMMANDS)[path]
    outputs = [p for p in _params(cmd) if p.param_type_name == "option" and "--output" in p.opts]
    assert len(outputs) == 1 and sorted(outputs[0].opts) == ["--output", "-o"]
    visible = [o for p in _params(cmd) if p.param_type_name == "option" and not p.hidden for o in p.opts]
    assert "--out" not in visible  # the old spelling is a hidden alias
    assert not re.search(r"--out\s", _help_text(path))


def test_no_command_shows_an_out_option():
    for path, cmd in COMMANDS:
        for p in _params(cmd):
            if p.param_type_name == "option" and not p.hidden:
                assert "--out" not in p.opts, " ".join(path)


def test_repair_and_check_give_each_property_the_same_time():
    commands = dict(COMMANDS)
    (check_t,) = [p for p in _params(commands[("check",)]) if p.name == "timeout"]
    (repair_t,) = [p for p in _params(commands[("repair",)]) if p.name == "timeout"]
    assert check_t.default == repair_t.default == 60.0
    assert "per property" in check_t.help and "per property" in repair_t.help


def test_repair_calls_its_patch_or_finetune_choice_strategy_and_check_method_stays_the_engine():
    text = _help_text(("repair",))
    assert re.search(r"--strategy\s+NAME\s+patch: add a local patch", text)
    assert "--method" not in text
    assert re.search(r"--method\s+NAME\s", _help_text(("check",)))


MODEL = "models/pool/lppo/lppo_colon3_s000.onnx"


@pytest.mark.parametrize(
    ("option", "value"), [("--strategy", "bogus"), ("--method", "bogus")], ids=["new", "old alias"]
)
def test_repair_strategy_and_its_old_spelling_method_are_checked_alike(tmp_path, option, value):
    res = runner.invoke(app, ["repair", MODEL, "-o", str(tmp_path / "r.onnx"), option, value])
    assert res.exit_code == 2 and res.stdout == ""
    assert res.stderr.splitlines() == [f"error: {option} must be one of patch, finetune, got 'bogus'"]
    assert list(tmp_path.iterdir()) == []


def test_repair_refuses_two_different_strategies(tmp_path):
    args = ["repair", MODEL, "-o", str(tmp_path / "r.onnx"), "--strategy", "finetune", "--method", "patch"]
    res = runner.invoke(app, args)
    assert res.exit_code == 2 and "--method is the old name of --strategy" in res.stderr


@pytest.mark.parametrize("spelling", ["-o", "--output", "--out"])
def test_train_output_old_and_new_spellings_reach_the_same_check(tmp_path, spelling):
    (tmp_path / "afile").write_text("x")
    res = runner.invoke(app, ["train", spelling, str(tmp_path / "afile"), "--no-progress"])
    assert res.exit_code == 2, res.output
    assert res.stderr.splitlines() == [f"error: --output {tmp_path / 'afile'} is a file, expected a folder"]


def test_train_refuses_two_different_outputs(tmp_path):
    res = runner.invoke(app, ["train", "-o", str(tmp_path / "a"), "--out", str(tmp_path / "b")])
    assert res.exit_code == 2 and "give the output once" in res.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("spelling", ["-o", "--output", "--out"])
def test_sim_render_output_old_and_new_spellings_reach_the_same_check(spelling):
    res = runner.invoke(app, ["sim", "render", spelling, "run.txt"])
    assert res.exit_code == 2
    assert res.stderr.splitlines() == ["error: --output run.txt must end in .png, .pdf or .svg"]


@pytest.mark.parametrize(
    "args",
    [
        ["repair", "models/pool/lppo/lppo_colon3_s000.onnx", "-o", "x.onnx",
         "--strategy", "patch", "--method", "finetune"],
        ["sim", "render", "lumen", "-o", "run.png", "--out", "other.png"],
        ["train", "-o", "pool", "--out", "elsewhere", "--seeds", "0"],
    ],
)  # fmt: skip
def test_a_new_spelling_typed_equal_to_its_default_still_conflicts_with_the_old_one(args: list[str]) -> None:
    from typer.testing import CliRunner

    from colonverify.cli import app

    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2 and "not both" in res.output, res.output
