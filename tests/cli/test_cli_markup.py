"""Names and paths the user chose are shown as typed, never read as Rich markup.

A property named ``[/]`` or a model at ``a[/b].onnx`` once made ``check`` and ``select`` fail with
Rich's MarkupError (exit 4, "internal error") after the verification had finished.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from colonverify.cli import app

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "models" / "pool" / "ppo" / "ppo_colon3_s000.onnx"  # violates the property of _toml
NAMES = ["[/]", "a[/bold]b", "[red]x"]


def _toml(folder: Path, name: str) -> Path:
    path = folder / "p.toml"
    path.write_text(f'name = "{name}"\ndefault = [0.0, 0.6]\nforbidden = "up"\n')
    return path


@pytest.mark.parametrize("name", NAMES)
def test_check_shows_a_property_name_with_brackets_as_typed(tmp_path: Path, name: str) -> None:
    res = CliRunner().invoke(app, ["check", str(MODEL), str(_toml(tmp_path, name))], env={"COLUMNS": "200"})
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert res.exit_code == 1, res.output
    assert any(line.split()[0] == name for line in res.stdout.splitlines() if "violated" in line)


def test_check_and_select_show_a_model_path_with_brackets_as_typed(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # paths are shown relative to here
    folder = tmp_path / "g[red]" / "a["
    folder.mkdir(parents=True)
    model = folder / "b].onnx"  # the path reads g[red]/a[/b].onnx
    shutil.copy(MODEL, model)
    env = {"COLUMNS": "200"}
    prop = _toml(tmp_path, "[/]")
    res = CliRunner().invoke(app, ["check", str(model), str(prop)], env=env)
    assert res.exit_code == 1, (res.output, res.exception)
    assert "g[red]/a[/b].onnx" in res.stdout
    args = ["select", str(tmp_path / "g[red]"), "-p", str(prop), "--workers", "0", "--no-progress"]
    res = CliRunner().invoke(app, args, env=env)
    assert res.exit_code == 1, (res.output, res.exception)  # no safe model
    assert "g[red]/a[/b].onnx" in res.stdout and "[/]" in res.stdout
    assert any(line.split()[:2] == ["a[", "1"] for line in res.stdout.splitlines())  # Table II's group row
