"""One vocabulary across the commands: help text shown as written, value names, output spellings.

A user's second day (issue 26): Rich markup ate ``[cluster]`` from ``select --executor``'s help; values
were named ``SECONDS``, ``COUNT_TIMEOUT``, ``TOP``, ``REPORT`` or ``OUT`` depending on the option; the
output was ``--out`` in ``train`` / ``sim render`` but ``-o/--output`` elsewhere; ``repair --method``
meant patch/finetune while ``check --method`` is the engine; ``repair --timeout`` defaulted to 30 s per
property and ``check``'s to 60. The old spellings (``--out``, ``repair --method``, ``--colons``, ``--plot``,
``sim run --policy``) were kept as hidden aliases for a while; a 0.x package keeps none, so they are refused.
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
    assert not re.search(r"--out\s", _help_text(path))


def test_no_command_has_a_hidden_option_or_an_out_option():
    for path, cmd in COMMANDS:
        for p in _params(cmd):
            if p.param_type_name == "option":
                assert not p.hidden and "--out" not in p.opts, " ".join(path)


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


def test_repair_strategy_is_checked(tmp_path):
    res = runner.invoke(app, ["repair", MODEL, "-o", str(tmp_path / "r.onnx"), "--strategy", "bogus"])
    assert res.exit_code == 2 and res.stdout == ""
    assert res.stderr.splitlines() == ["error: --strategy must be one of patch, finetune, got 'bogus'"]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("spelling", ["-o", "--output"])
def test_train_output_spellings_reach_the_same_check(tmp_path, spelling):
    (tmp_path / "afile").write_text("x")
    res = runner.invoke(app, ["train", spelling, str(tmp_path / "afile"), "--no-progress"])
    assert res.exit_code == 2, res.output
    assert res.stderr.splitlines() == [f"error: --output {tmp_path / 'afile'} is a file, expected a folder"]


@pytest.mark.parametrize("spelling", ["-o", "--output"])
def test_sim_render_output_spellings_reach_the_same_check(spelling):
    res = runner.invoke(app, ["sim", "render", spelling, "run.txt"])
    assert res.exit_code == 2
    assert res.stderr.splitlines() == ["error: --output run.txt must end in .png, .pdf or .svg"]


@pytest.mark.parametrize(
    ("args", "old"),
    [
        (["repair", MODEL, "-o", "{tmp}/x.onnx", "--method", "finetune"], "--method"),
        (["sim", "render", "lumen", "-o", "{tmp}/run.png", "--out", "{tmp}/other.png"], "--out"),
        (["sim", "run", "--policy", "random"], "--policy"),
        (["train", "-o", "{tmp}/pool", "--out", "{tmp}/elsewhere", "--seeds", "0"], "--out"),
        (["eval", "models/pool8", "--colons", "colon0"], "--colons"),
        (["eval", "models/pool8", "--plot", "{tmp}/curves.png"], "--plot"),
    ],
    ids=lambda a: a if isinstance(a, str) else " ".join(a[:2]),
)
def test_an_old_spelling_is_refused_before_any_work(tmp_path, args: list[str], old: str) -> None:
    res = runner.invoke(app, [a.format(tmp=tmp_path) for a in args])
    assert res.exit_code == 2 and res.stdout == "", res.output
    assert f"No such option: {old}" in res.stderr
    assert list(tmp_path.iterdir()) == []
