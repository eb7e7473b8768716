"""The package's import graph: no cycles, and every import points down the layers (issue 27).

Every module under ``colonverify/`` is parsed with ``ast`` (nothing is imported) and every internal import is
collected: at module level and inside functions, under ``if TYPE_CHECKING:`` too, in each spelling
(``import colonverify.x``, ``from colonverify.x import y``, ``from colonverify import x``, relative imports)
and, for imports made by name, every string that is exactly a module's dotted name
(``importlib.import_module("colonverify.verify")``, the root package's table of lazy imports). An import of
a name defined in a package's ``__init__.py`` is an import of the package; ``from pkg import sub`` of a
submodule is an import of the submodule. (The engine registry's entry points, ``"module:function"``
strings in ``colonverify.engines``, are data that ``colonverify.verify`` imports by name: it is that import
which counts, from the verify layer.)

The layers, bottom to top (a module is in the layer of the longest dotted prefix listed; a package's
``__init__.py`` is in the package's layer):

1. base: ``errors``, ``version``, ``observation``, ``paths``, ``numbers``, ``threads``, ``atomic``,
   ``network``, ``engines``, ``figures``, ``rounding``, ``cluster``, ``executor``: vocabulary and
   plumbing that knows no property, model or engine;
2. properties: ``colonverify.properties`` (the one property form, its formats and its geometry);
3. bounds: ``colonverify.bounds`` (bound propagation over a Network);
4. proof: ``colonverify.proof`` (certificates and their independent checker);
5. loaders: ``colonverify.loaders`` (model files -> Network, the runtime replay, the self-check);
6. verify: ``colonverify.verify`` (the engines, verdicts as JSON, their words and VNN-COMP files);
7. env: ``colonverify.env`` (the colon simulator);
8. pool: ``colonverify.pool`` (a pool's model files, their sidecars and groups);
9. evaluation: ``colonverify.evaluation`` (a pool in the simulator: Table I) and
   ``colonverify.pool_figures`` (a pool's learning curves and evaluation figures);
10. train: ``colonverify.train``;
11. select: ``colonverify.select``;
12. api: ``colonverify`` itself (the public API, imported lazily);
13. cli: ``colonverify.cli``;
14. main: ``colonverify.__main__``.

A module may import from lower layers, and from its own layer as long as no cycle forms; never from a
higher one. A new module needs a place here (the test names modules that have none).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "colonverify"

LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    (
        "base",
        (
            "colonverify.errors",
            "colonverify.version",
            "colonverify.observation",
            "colonverify.paths",
            "colonverify.numbers",
            "colonverify.threads",
            "colonverify.atomic",
            "colonverify.network",
            "colonverify.engines",
            "colonverify.figures",
            "colonverify.rounding",
            "colonverify.cluster",
            "colonverify.executor",
        ),
    ),
    ("properties", ("colonverify.properties",)),
    ("bounds", ("colonverify.bounds",)),
    ("proof", ("colonverify.proof",)),
    ("loaders", ("colonverify.loaders",)),
    ("verify", ("colonverify.verify",)),
    ("env", ("colonverify.env",)),
    ("pool", ("colonverify.pool",)),
    ("evaluation", ("colonverify.evaluation", "colonverify.pool_figures")),
    ("train", ("colonverify.train",)),
    ("select", ("colonverify.select",)),
    ("api", ("colonverify",)),
    ("cli", ("colonverify.cli",)),
    ("main", ("colonverify.__main__",)),
)
"""Bottom to top: (layer, module prefixes). Written out here, not derived from the code."""


def module_files() -> dict[str, Path]:
    """Every module of the package by dotted name (a package by its own name, for its ``__init__.py``)."""
    found = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        found[".".join(parts)] = path
    return found


MODULES = module_files()


def _resolve(name: str) -> str | None:
    """The module that ``name`` (a module, or a name defined in one) belongs to; None if not internal."""
    parts = name.split(".")
    while parts:
        dotted = ".".join(parts)
        if dotted in MODULES:
            return dotted
        parts.pop()
    return None


def _docstrings(tree: ast.Module) -> set[int]:
    """ids of the string constants that are docstrings or bare string statements (never an import)."""
    return {
        id(node.value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
    }


def imports_of(module: str) -> Iterator[tuple[str, int]]:
    """``(imported module, line)`` for every internal import written in ``module`` (module docstring)."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    skip = _docstrings(tree)
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            subs = [f"{source}.{a.name}" for a in node.names if f"{source}.{a.name}" in MODULES]
            names = subs if len(subs) == len(node.names) else [source, *subs]
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip:
            if node.value.startswith("colonverify.") and node.value in MODULES:
                names = [node.value]
        for name in names:
            if name == "colonverify" or name.startswith("colonverify."):
                target = _resolve(name)
                if target is not None and target != module:
                    yield target, node.lineno


GRAPH: dict[str, dict[str, int]] = {}
for _module in MODULES:
    GRAPH[_module] = {}
    for _target, _line in imports_of(_module):
        GRAPH[_module].setdefault(_target, _line)


def layer_of(module: str) -> int | None:
    """Index in ``LAYERS`` of the longest prefix of ``module`` listed there (None: not placed)."""
    best, best_len = None, -1
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = index, len(prefix)
    return best


def cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each as one cycle through it."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(_one_cycle(graph, set(component)))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def _one_cycle(graph: dict[str, dict[str, int]], component: set[str]) -> list[str]:
    """A shortest cycle inside a strongly connected component, from its smallest module back to it."""
    start = min(component)
    paths = {start: [start]}
    queue = [start]
    while queue:
        v = queue.pop(0)
        for w in sorted(graph[v]):
            if w == start:
                return paths[v] + [start]
            if w in component and w not in paths:
                paths[w] = paths[v] + [w]
                queue.append(w)
    return sorted(component)  # pragma: no cover (a component always holds a cycle)


def _describe(cycle: list[str]) -> str:
    return " -> ".join(
        f"{a} (line {GRAPH[a][b]})" if b is not None else a for a, b in zip(cycle, [*cycle[1:], None])
    )


def test_the_graph_is_read() -> None:
    """The collector sees what it must: a function-level import, a lazy import by name, ``__main__``."""
    assert len(MODULES) > 100
    assert "colonverify.verify" in GRAPH["colonverify"]  # importlib.import_module("colonverify.verify")
    assert "colonverify.cli" in GRAPH["colonverify.__main__"]
    assert "colonverify.loaders" in GRAPH["colonverify.verify.count"]  # inside measure_rate


def test_every_module_has_a_layer() -> None:
    unplaced = sorted(m for m in MODULES if layer_of(m) is None)
    assert not unplaced, f"modules in no layer of tests/test_layers.py: {', '.join(unplaced)}"


def test_no_import_cycles() -> None:
    found = cycles(GRAPH)
    assert not found, "import cycles:\n" + "\n".join(_describe(c) for c in found)


def test_imports_point_down_the_layers() -> None:
    upward = []
    for module, targets in sorted(GRAPH.items()):
        here = layer_of(module)
        for target, line in sorted(targets.items()):
            there = layer_of(target)
            if here is not None and there is not None and there > here:
                upward.append(
                    f"{module} (line {line}, layer {LAYERS[here][0]}) imports {target} "
                    f"(layer {LAYERS[there][0]})"
                )
    assert not upward, "imports from a higher layer:\n" + "\n".join(upward)
