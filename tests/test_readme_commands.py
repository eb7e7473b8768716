"""Every command and Python example of the README and of docs/ runs as written (budgets shortened), so
none can drift.

The README and every ``docs/*.md`` are parsed when the tests are collected, as one text: the README
first, then the docs files sorted by name (``DOC_FILES``). Every line of their ```bash blocks (``\\``
continuations joined, comments dropped) is one snippet, every ```python block another, in that order (a
snippet shown in two places counts once, where it is first shown). They run in one folder laid out like
the checkout (``models/``, ``properties/``, ``examples/``, ``benchmarks/`` linked in) plus the inputs
the docs name without shipping or making them (``FROM_NOWHERE``, made from the shipped models), so a
command may use what an earlier one wrote, in its file or an earlier one (``out/policy.onnx``). A snippet that
needs such an earlier output first runs every earlier snippet not run yet; these are in the slow suite,
as are the expensive commands (``SLOW``). ``colonverify`` runs as ``python -m colonverify``; budget
options are shortened by ``SHORTER`` and ``APPENDED``; ``SKIPPED`` lists what cannot run in a test.

A command passes when it exits with a code it documents for a finished run (0, or 1 where the answer is a
verdict: "violated", "none safe", "not verified"), prints no traceback and no ``error:`` line, and writes
the outputs it names (``--out``, ``-o``, ``--csv``, ``--report``, ``> FILE``, ...).
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass
from importlib.util import find_spec
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOC_FILES = (README, *sorted((ROOT / "docs").glob("*.md")))
"""The files whose snippets run, in the one order they run in (an earlier snippet's outputs are there for
a later one, in any file): the README, then the docs files by name."""

LINKED = ("models", "properties", "examples", "benchmarks", "vnncomp_scripts")
"""Folders of the checkout that the docs' relative paths name (their files are linked, not copied)."""

SHIPPED = ROOT / "models" / "pool"
FROM_NOWHERE = {
    "policy.onnx": SHIPPED / "lppo" / "lppo_colon3_s000.onnx",
    "policy_safe.onnx": SHIPPED / "lppo_cert" / "lppo_colon3_s000.onnx",
    "my_prop.toml": ROOT / "properties" / "theta_up.toml",
    # a pool for `select pool/` and `eval pool/`; seed 7, so `train --seeds 0` into it trains a new policy
    **{
        f"pool/{g}/{g}_colon3_s007{ext}": SHIPPED / g / f"{g}_colon3_s007{ext}"
        for g in ("lppo", "ppo")
        for ext in (".onnx", ".json")
    },
}
"""Inputs some commands of the docs take without saying where they come from, and what stands in for them."""

SHORTER = {
    "--seeds": "0",
    "--total-timesteps": "64",
    "--eval-episodes": "1",
    "--episodes": "2",
    "--timeout": "10",
    "--steps": "20",
    "--envs": "8",
    "--rounds": "1",
    "--repair-rounds": "1",
    "--workers": "1",
}
"""Budget options and the value a test runs them with."""

APPENDED = {
    "train": ("--total-timesteps", "64", "--eval-episodes", "1", "--workers", "1"),
    "train --certify": ("--repair-rounds", "1"),
    "repair": ("--rounds", "1", "--episodes", "2", "--timeout", "10"),
    "eval": ("--episodes", "2"),
    "sim run": ("--episodes", "2"),
    "sim render": ("--frames", "1"),
    "select": ("--timeout", "10"),
}
"""Budget options added where the docs leave them at their (long) defaults (``train --certify``: a
``train`` command with ``--certify``)."""

SKIPPED = {
    "pip install": "installs the package: the tests run the installed one",
    "python -m pytest": "the test suite itself",
    "examples/reproduce.sh": "the whole paper pipeline (minutes to an hour); its parts are the commands here",
    "../shared/": "needs the VNN-COMP benchmark files next to the checkout",
    "--executor ray": "starts a Ray cluster (tests/select/test_select_ray.py, slow suite)",
}
"""A snippet containing the key is not run, for the reason given."""

OPTIONAL = ("stable_baselines3",)
"""Packages an example of the docs uses that colonverify does not depend on: skipped where not installed."""

FAST = ("check", "sim run", "")
"""Subcommands cheap enough for the fast suite ('': ``colonverify --help``, ``python examples/...``)."""
SLOW_WORDS = ("--count", "stable_baselines3")
"""Snippets with one of these are in the slow suite whatever their subcommand."""

VERDICT_COMMANDS = ("check", "select", "repair")
"""Subcommands whose exit code 1 is an answer (violated / none safe / not verified), not a failure."""

OUTPUT_OPTIONS = ("--out", "-o", "--output", "--plot", "--eval-plot", "--curves", "--csv", "--report")
OUTPUT_OPTIONS += ("--result-file", "--export-safe")
"""Options naming a file or folder that the command promises to write."""

PATH_SUFFIXES = (".onnx", ".pt", ".pth", ".zip", ".toml", ".vnnlib", ".gz", ".csv", ".json", ".py", ".sh")
QUOTED_PATH = re.compile(r"[\"']([\w./-]+(?:" + "|".join(map(re.escape, PATH_SUFFIXES)) + r"))[\"']")
"""A file name in quotes, in a Python block."""


@dataclass(frozen=True)
class Snippet:
    """One command (``kind`` bash) or Python block (``kind`` python) of ``source`` (a path from the
    checkout's root), numbered in the order of ``DOC_FILES``."""

    index: int
    kind: str
    text: str
    source: str = "README.md"

    @property
    def skip_reason(self) -> str | None:
        return SKIP_REASONS.get(self.index)

    @property
    def argv(self) -> list[str]:
        """What runs: the command with budgets shortened, or this Python on the block."""
        if self.kind == "python":
            return [sys.executable, "-c", self.text]
        args = _shortened(shlex.split(self.text))
        if ">" in args:
            args = args[: args.index(">")]
        extra = [*APPENDED.get(self.subcommand, ())]
        for key, more in APPENDED.items():  # "train --certify": a train command with --certify
            command, _, flag = key.partition(" -")
            if flag and command == self.subcommand and f"-{flag}" in args:
                extra += more
        for flag, value in zip(extra[::2], extra[1::2]):
            if flag not in args:
                args += [flag, value]
        if args[0] == "colonverify":
            return [sys.executable, "-m", "colonverify", *args[1:]]
        return [sys.executable, *args[1:]] if args[0] == "python" else args

    @property
    def subcommand(self) -> str:
        """``check``, ``sim run``, ...: the words after ``colonverify`` before the first option or path."""
        args = shlex.split(self.text) if self.kind == "bash" else []
        if not args or args[0] != "colonverify":
            return ""
        words = []
        for arg in args[1:3]:
            if arg.startswith("-") or "/" in arg or "." in arg:
                break
            words.append(arg)
        return " ".join(words)

    @property
    def stdout_to(self) -> str | None:
        args = shlex.split(self.text) if self.kind == "bash" else []
        return args[args.index(">") + 1] if ">" in args else None

    @property
    def outputs(self) -> list[str]:
        args = self.argv
        named = [value for flag, value in zip(args, args[1:]) if flag in OUTPUT_OPTIONS]
        return named + ([self.stdout_to] if self.stdout_to else [])

    @property
    def inputs(self) -> list[str]:
        """The paths it reads (a heuristic: path-like arguments or quoted strings that are no outputs)."""
        if self.kind == "python":
            return QUOTED_PATH.findall(self.text)
        args = self.argv[1:]
        return [
            a
            for a in args
            if ("/" in a or a.endswith(PATH_SUFFIXES)) and not a.startswith("-") and a not in self.outputs
        ]

    @property
    def self_contained(self) -> bool:
        """Runs in a fresh workspace: every input is shipped or stands in for one from nowhere."""
        return all(_in_fresh_workspace(path) for path in self.inputs)

    @property
    def fast(self) -> bool:
        return self.self_contained and self.subcommand in FAST and not any(w in self.text for w in SLOW_WORDS)

    @property
    def exit_codes(self) -> tuple[int, ...]:
        return (0, 1) if self.subcommand.split(" ")[0] in VERDICT_COMMANDS else (0,)

    @property
    def test_id(self) -> str:
        if self.kind == "bash":
            return self.text
        return "python: " + next(line for line in reversed(self.text.splitlines()) if line.strip())


def _shortened(args: list[str]) -> list[str]:
    """``args`` with each budget option's value replaced by ``SHORTER``'s and ``[OPTIONAL ...]`` dropped."""
    out: list[str] = []
    depth = 0
    for arg in args:
        if arg.startswith("["):  # a synopsis's optional part, e.g. [-p PROPS ...]
            depth += 1
        if depth:
            depth -= arg.endswith("]")
            continue
        out.append(SHORTER[out[-1]] if out and out[-1] in SHORTER else arg)
    return out


def _in_fresh_workspace(path: str) -> bool:
    top = Path(path).parts[0] if Path(path).parts else path
    if top in LINKED:
        return (ROOT / path).exists()
    return any(name == path.rstrip("/") or name.startswith(path.rstrip("/") + "/") for name in FROM_NOWHERE)


def _blocks(text: str) -> list[tuple[str, str]]:
    """Every bash command line and Python block of ``text`` as (kind, text), in order."""
    found: list[tuple[str, str]] = []
    for kind, body in re.findall(r"^```(bash|python)\n(.*?)^```", text, flags=re.M | re.S):
        if kind == "python":
            found.append((kind, body))
            continue
        for line in body.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)  # comments dropped
            line = " ".join(w if w == ">" else shlex.quote(w) for w in words)
            if line:
                found.append((kind, line))
    return found


def readme_snippets(text: str) -> list[Snippet]:
    """Every bash command line and Python block of ``text``, in order (a line shown twice counts once)."""
    unique = list(dict.fromkeys(_blocks(text)))
    return [Snippet(i, kind, body) for i, (kind, body) in enumerate(unique)]


def doc_snippets(paths: tuple[Path, ...] = DOC_FILES) -> list[Snippet]:
    """The snippets of ``paths`` read as one text in that order, each from the file that first shows it
    (a line shown twice, in one file or two, counts once)."""
    first_in: dict[tuple[str, str], str] = {}
    for path in paths:
        for found in _blocks(path.read_text()):
            first_in.setdefault(found, path.relative_to(ROOT).as_posix())
    return [Snippet(i, kind, body, source) for i, ((kind, body), source) in enumerate(first_in.items())]


SNIPPETS = doc_snippets()


def _skip_reasons(snippets: list[Snippet]) -> dict[int, str]:
    """Why each skipped snippet is not run: ``SKIPPED``; a Python block importing an optional package
    that is not installed (``OPTIONAL``); or a command that reads a file only a skipped snippet writes."""
    reasons: dict[int, str] = {}
    for snippet in snippets:
        why = next((why for key, why in SKIPPED.items() if key in snippet.text), None)
        missing = [
            name
            for name in OPTIONAL
            if re.search(rf"^\s*(import|from)\s+{name}\b", snippet.text, re.M) and find_spec(name) is None
        ]
        if why is None and snippet.kind == "python" and missing:
            why = f"needs {missing[0]}, which is not installed (it is not a dependency of colonverify)"
        if why is None:
            skipped = [e for e in snippets[: snippet.index] if e.index in reasons]
            needed = next((p for p in snippet.inputs for e in skipped if p in e.text), None)
            if needed is not None:
                why = f"reads {needed}, which only a skipped snippet writes"
        if why is not None:
            reasons[snippet.index] = why
    return reasons


SKIP_REASONS = _skip_reasons(SNIPPETS)


def _params(snippets: list[Snippet]) -> list:
    """One test per snippet; of the fast commands only the first of each subcommand (or script, or of the
    Python blocks) stays fast."""
    params, fast_seen = [], set()
    for snippet in snippets:
        family = "python" if snippet.kind == "python" else snippet.subcommand or snippet.text.split()[:2]
        family = str(family)
        marks = []
        if snippet.skip_reason:
            marks.append(pytest.mark.skip(reason=snippet.skip_reason))
        elif not snippet.fast or family in fast_seen:
            marks.append(pytest.mark.slow)
        else:
            fast_seen.add(family)
        params.append(pytest.param(snippet, id=snippet.test_id, marks=marks))
    return params


def _link_tree(src: Path, dst: Path) -> None:
    """``dst`` as real folders with every file of ``src`` linked in (a store written below stays in dst)."""
    for path in src.rglob("*"):
        rel = path.relative_to(src)
        if any(part.startswith(".") or part == "__pycache__" for part in rel.parts):
            continue
        if path.is_dir():
            (dst / rel).mkdir(parents=True, exist_ok=True)
        else:
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            (dst / rel).symlink_to(path)


class Workspace:
    """The folder the snippets run in, and which of them have run there."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.done: dict[int, subprocess.CompletedProcess] = {}
        for name in LINKED:
            if (ROOT / name).is_dir():
                _link_tree(ROOT / name, path / name)
        for name, src in FROM_NOWHERE.items():
            (path / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(src, path / name)

    def run(self, snippet: Snippet) -> subprocess.CompletedProcess:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "COLUMNS": str(WIDTH)}
        proc = subprocess.run(
            snippet.argv, cwd=self.path, env=env, capture_output=True, text=True, timeout=600
        )
        if snippet.stdout_to is not None:
            (self.path / snippet.stdout_to).write_text(proc.stdout)
        self.done[snippet.index] = proc
        return proc


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Workspace:
    return Workspace(tmp_path_factory.mktemp("readme"))


def _assert_ran_as_documented(snippet: Snippet, proc: subprocess.CompletedProcess, where: Path) -> None:
    shown = f"{snippet.source}: {snippet.text if snippet.kind == 'bash' else 'python block'}\n"
    shown += f"exit {proc.returncode}\n"
    assert proc.returncode in snippet.exit_codes, shown + proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, shown + proc.stderr[-3000:]
    errors = [line for line in proc.stderr.splitlines() if line.startswith(("error:", "internal error"))]
    assert not errors, shown + proc.stderr[-3000:]
    for out in snippet.outputs:
        path = where / out
        assert path.exists() and (path.is_file() or any(path.iterdir())), f"{out} was not written"
        assert not path.is_file() or path.stat().st_size > 0, f"{out} is empty"
    if "--json" in snippet.argv or (snippet.stdout_to or "").endswith(".json"):
        json.loads(proc.stdout)
    elif snippet.kind == "bash" and snippet.text.startswith("colonverify"):  # our output, not a script's
        assert_readable_at(WIDTH, proc.stdout, shown)


WIDTH = 80
"""Every command runs piped at this width: its human output must fit it, nothing cut."""


def assert_readable_at(width: int, text: str, shown: str = "") -> None:
    """Human output fits ``width`` columns (a longer line is one unbreakable word, e.g. a long path) and no
    cell was cut short with an ellipsis, so two rows or columns never read alike."""
    for line in text.splitlines():
        assert len(line) <= width or " " not in line.strip(), f"{shown}line over {width} columns:\n{line}"
    assert "…" not in text, f"{shown}a name or header was cut:\n{text}"


@pytest.mark.parametrize("snippet", _params(SNIPPETS))
def test_readme_snippet_runs(snippet: Snippet, workspace: Workspace) -> None:
    if not snippet.self_contained:  # it reads what earlier snippets write: run those first
        for earlier in SNIPPETS[: snippet.index]:
            if earlier.index not in workspace.done and not earlier.skip_reason:
                proc = workspace.run(earlier)
                assert proc.returncode in earlier.exit_codes, (
                    f"earlier ({earlier.source}): {earlier.text}\n{proc.stderr[-3000:]}"
                )
    _assert_ran_as_documented(snippet, workspace.run(snippet), workspace.path)


def test_the_readme_is_parsed() -> None:
    """The parser finds the README's commands and the docs' (an empty parse would make the tests above
    vacuous), and the README shows the main commands itself and points to every docs file."""
    bash = [s for s in SNIPPETS if s.kind == "bash" and not s.skip_reason]
    readme = [s for s in bash if s.source == "README.md"]
    assert len(bash) >= 15 and {"check", "select", "train", "eval", "sim run", "repair"} <= {
        s.subcommand for s in readme
    }
    assert any(s.kind == "python" and s.source == "README.md" for s in SNIPPETS)
    assert sum(s.kind == "python" for s in SNIPPETS) >= 2
    assert DOC_FILES[0] == README and len(DOC_FILES) > 1
    docs = [path.relative_to(ROOT).as_posix() for path in DOC_FILES[1:]]
    assert all(any(s.source == doc for s in SNIPPETS) for doc in docs)  # every docs file shows a command
    assert all(doc in README.read_text() for doc in docs)  # and the README points to it
    assert any(s.fast for s in SNIPPETS) and any(not s.fast for s in SNIPPETS)
    shortened = next(s for s in bash if "--seeds" in s.text).argv
    assert shortened[shortened.index("--seeds") + 1] == "0"
