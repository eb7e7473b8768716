"""VNN-LIB reader and writer (the VNN-COMP property format), to and from ``Property``.

The asserted formula (linear atoms, ``and``/``or`` nested freely) is the UNSAFE set; it is expanded into
disjunctive normal form and regrouped by input box. Strict inequalities are read as non-strict (only
enlarges the unsafe set). An empty ``(or)`` and an empty input box are errors, not dropped: either would
make the property hold for no reason of the network's.
"""

from __future__ import annotations

import gc
import re
import zlib
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import NamedTuple

import numpy as np

from colonverify.errors import PropertyParseError
from colonverify.properties.property import Box, HalfSpaces, Property, Region

_VAR = re.compile(r"^([XY])_(0|[1-9][0-9]*)$")  # X_01 is another symbol, not X_1
_NUMBER = re.compile(r"^[+-]?([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][+-]?[0-9]+)?$")
"""SMT-LIB decimals (and scientific notation, as VNN-COMP files use); no nan, inf, or ``0_6``."""
_TOKEN = re.compile(r';[^\n]*|[()]|\|[^|]*\||"[^"]*"|[|"]|[^\s();|"][^\s();]*')
"""A comment, a parenthesis, a quoted symbol or string, an unterminated quote, or a plain token."""
MAX_ABS_CONSTANT = 1e15
"""Larger constants are refused: they cannot be verified meaningfully in float64 arithmetic."""
MAX_DEPTH = 200
"""Deepest nesting of parentheses accepted (VNN-COMP files use fewer than 10)."""
_IGNORED_COMMANDS = {"check-sat", "get-model", "set-logic", "set-info", "set-option"}
MAX_TEXT_BYTES = 64 << 20
"""Largest property text read (plain or decompressed); the largest VNN-COMP files are about 10 MB."""
MAX_DNF_TERMS = 100_000
"""Most cases (conjunctions) the formula may expand to."""
MAX_DNF_ATOMS = 1_000_000
"""Most constraints over all cases together (a 2 KB file of nested ``or``s could take gigabytes)."""


class _Tok(NamedTuple):
    text: str
    line: int


@dataclass
class _Linear:
    """``sum coef[v] * v + const``; variables are ("X", i) or ("Y", j). Exact rationals: a term that cancels
    is 0 and a constant comparison is decided as written, not after float rounding (``1e15 * 49 * (Y/49)``
    minus ``1e15 * Y`` is no ``0.125 Y``, ``0.1 + 0.2 <= 0.3`` is true); floats only in the Property."""

    coef: dict[tuple[str, int], Fraction]
    const: Fraction

    def scaled(self, c: Fraction) -> _Linear:
        return _Linear({v: c * a for v, a in self.coef.items()}, c * self.const)

    def plus(self, other: _Linear) -> _Linear:
        coef = dict(self.coef)
        for v, a in other.coef.items():
            coef[v] = coef.get(v, _ZERO) + a
        return _Linear(coef, self.const + other.const)


_ZERO, _ONE = Fraction(0), Fraction(1)


@dataclass
class _Atom:
    """The constraint ``expr <= 0`` and the line it came from."""

    expr: _Linear
    line: int


class _Reader:
    def __init__(self, text: str, path: str) -> None:
        self.path = path
        self.tokens = self._tokenize(text)
        self.inputs: dict[int, int] = {}
        self.outputs: dict[int, int] = {}

    def error(self, line: int | None, message: str) -> PropertyParseError:
        return PropertyParseError(self.path, message, line)

    def head(self, node: list, what: str) -> tuple[int, str, list]:
        """An s-expression's line, its operator or command, and its arguments."""
        line, args = node[0], node[1:]
        if not args or not isinstance(args[0], _Tok):
            raise self.error(line, f"expected {what} after '('")
        return line, args[0].text, args

    def _tokenize(self, text: str) -> list[_Tok]:
        """Parentheses, ``|quoted|`` / ``"string"`` symbols and plain tokens, with their lines (``;`` starts a
        comment), by one regular expression."""
        tokens: list[_Tok] = []
        line, pos = 1, 0
        for m in _TOKEN.finditer(text):
            start = m.start()
            line += text.count("\n", pos, start)
            pos = start
            tok = m.group()
            if tok[0] == ";":
                continue
            if tok in ("|", '"'):
                raise self.error(line, f"unterminated {tok}...{tok}")
            tokens.append(_Tok(tok, line))
        return tokens

    def parse_sexprs(self) -> list[list | _Tok]:
        stack: list[list] = [[]]  # the open lists, each starting with its '(' line
        for tok in self.tokens:
            if tok.text == "(":
                new: list = [tok.line]
                stack[-1].append(new)
                stack.append(new)
                if len(stack) - 1 > MAX_DEPTH:
                    raise self.error(tok.line, f"parentheses nested more than {MAX_DEPTH} deep")
            elif tok.text == ")":
                if len(stack) == 1:
                    raise self.error(tok.line, "unbalanced ')'")
                stack.pop()
            else:
                stack[-1].append(tok)
        if len(stack) != 1:
            raise self.error(stack[-1][0], "unbalanced '(' (missing ')')")
        return stack[0]

    # --- terms -----------------------------------------------------------------------------------------

    def variable(self, tok: _Tok) -> tuple[str, int]:
        m = _VAR.match(tok.text)
        if not m:
            raise self.error(tok.line, f"unknown symbol {tok.text!r}")
        kind, idx = m.group(1), int(m.group(2))
        declared = self.inputs if kind == "X" else self.outputs
        if idx not in declared:
            count = len(declared)
            what = "inputs" if kind == "X" else "outputs"
            have = f"{kind}_0..{kind}_{count - 1}" if count else "none"
            raise self.error(tok.line, f"{tok.text} is not declared (file declares {count} {what}: {have})")
        return (kind, idx)

    def number(self, tok: _Tok) -> Fraction:
        if not abs(float(tok.text)) <= MAX_ABS_CONSTANT:
            raise self.error(tok.line, f"constant {tok.text} is too large (|c| > {MAX_ABS_CONSTANT:g})")
        return Fraction(tok.text)  # the decimal as written, exactly

    def term(self, node: list | _Tok) -> _Linear:
        if isinstance(node, _Tok):
            if _NUMBER.match(node.text):
                return _Linear({}, self.number(node))
            if node.text.lstrip("+-").lower() in ("nan", "inf", "infinity") or node.text[:1].isdigit():
                raise self.error(node.line, f"{node.text!r} is not a finite decimal number")
            return _Linear({self.variable(node): _ONE}, _ZERO)
        line, op, args = self.head(node, "an operator")
        rest = [self.term(a) for a in args[1:]]
        if op == "+":
            out = _Linear({}, _ZERO)
            for t in rest:
                out = out.plus(t)
            return out
        if op == "-":
            if not rest:
                raise self.error(line, "'-' needs at least one argument")
            if len(rest) == 1:
                return rest[0].scaled(-_ONE)
            out = rest[0]
            for t in rest[1:]:
                out = out.plus(t.scaled(-_ONE))
            return out
        if op == "*":
            out = _Linear({}, _ONE)
            for t in rest:
                if t.coef and out.coef:
                    raise self.error(line, "product of two variables is not linear")
                if t.coef:
                    out = t.scaled(out.const)
                else:
                    out = out.scaled(t.const)
            return out
        if op == "/":
            if len(rest) != 2 or rest[1].coef or rest[1].const == 0:
                raise self.error(line, "'/' must divide by a nonzero constant")
            return rest[0].scaled(_ONE / rest[1].const)
        raise self.error(line, f"unsupported term operator {op!r} (use +, -, *, / with constants)")

    # --- formulas: DNF as a list of conjunctions of atoms ----------------------------------------------

    def formula(self, node: list | _Tok) -> list[list[_Atom]]:
        if isinstance(node, _Tok):
            if node.text == "true":
                return [[]]
            if node.text == "false":
                return []
            raise self.error(node.line, f"expected a constraint, got {node.text!r}")
        line, op, args = self.head(node, "an operator")
        if op == "and":
            dnf: list[list[_Atom]] = [[]]
            for sub in args[1:]:
                dnf = self._product(dnf, self.formula(sub), line)
            return dnf
        if op == "or":
            if len(args) == 1:  # false: as the whole formula the unsafe set is empty, so anything "holds"
                raise self.error(line, "empty (or): a disjunction of nothing states no unsafe input")
            out: list[list[_Atom]] = []
            for sub in args[1:]:
                out.extend(self.formula(sub))
                if len(out) > MAX_DNF_TERMS:
                    raise self.error(line, f"formula expands to more than {MAX_DNF_TERMS} cases")
            return out
        if op in ("<=", ">=", "<", ">", "="):
            if len(args) < 3:
                raise self.error(line, f"'{op}' needs two arguments")
            terms = [self.term(a) for a in args[1:]]
            atoms: list[_Atom] = []
            for lhs, rhs in zip(terms, terms[1:]):
                diff = lhs.plus(rhs.scaled(-_ONE))  # lhs - rhs
                if op in ("<=", "<", "="):
                    atoms.append(_Atom(diff, line))
                if op in (">=", ">", "="):
                    atoms.append(_Atom(diff.scaled(-_ONE), line))
            return [atoms]
        if op == "not":
            raise self.error(line, "'not' is not supported; state the unsafe set with <=, >=, and, or")
        raise self.error(line, f"unsupported operator {op!r}")

    def _product(self, a: list[list[_Atom]], b: list[list[_Atom]], line: int) -> list[list[_Atom]]:
        """The DNF of ``a and b``; ``a``'s lists may be reused (every list here is the formula's own)."""
        if len(a) * len(b) > MAX_DNF_TERMS:
            raise self.error(line, f"formula expands to more than {MAX_DNF_TERMS} cases")
        atoms = len(b) * sum(len(x) for x in a) + len(a) * sum(len(y) for y in b)
        if atoms > MAX_DNF_ATOMS:
            raise self.error(line, f"formula expands to more than {MAX_DNF_ATOMS} constraints")
        if len(b) == 1:  # a conjunction of one more case (every top-level assert): extend in place, so
            for x in a:  # n asserts cost O(n), not the O(n^2) of copying the conjunction each time
                x.extend(b[0])
            return a
        return [x + y for x in a for y in b]

    # --- top level -------------------------------------------------------------------------------------

    def read(self, name: str) -> Property:
        exprs = self.parse_sexprs()
        asserted: list[list | _Tok] = []
        exited: int | None = None
        for node in exprs:
            if isinstance(node, _Tok):
                raise self.error(node.line, f"unexpected {node.text!r} outside parentheses")
            line, cmd, args = self.head(node, "a command")
            if exited is not None:  # SMT-LIB reads nothing after (exit): a file that goes on means otherwise
                raise self.error(line, f"({cmd} ...) after (exit) on line {exited}: nothing after it is read")
            if cmd == "exit":
                exited = line
            elif cmd == "declare-const":
                self._declare(args, line)
            elif cmd == "assert":
                if len(args) != 2:
                    raise self.error(line, "assert takes exactly one formula")
                asserted.append(args[1])
            elif cmd in _IGNORED_COMMANDS:
                continue
            else:
                raise self.error(line, f"unsupported command {cmd!r}")
        self._check_declarations()
        if not self.inputs:
            raise self.error(None, "no input variables declared (expected (declare-const X_0 Real) ...)")
        if not self.outputs:
            raise self.error(None, "no output variables declared (expected (declare-const Y_0 Real) ...)")
        if not asserted:
            raise self.error(None, "no assert: the file does not describe any unsafe set")
        dnf: list[list[_Atom]] = [[]]
        for node in asserted:
            dnf = self._product(dnf, self.formula(node), node[0] if isinstance(node, list) else node.line)
        return self._to_property(dnf, name)

    def _declare(self, args: list, line: int) -> None:
        if len(args) != 3 or not all(isinstance(a, _Tok) for a in args[1:]):
            raise self.error(line, "declare-const takes a name and a sort, e.g. (declare-const X_0 Real)")
        name, sort = args[1].text, args[2].text
        if sort != "Real":
            raise self.error(line, f"{name} has sort {sort}; only Real is supported")
        m = _VAR.match(name)
        if not m:
            raise self.error(line, f"variable {name!r} must be named X_i (input) or Y_j (output)")
        table = self.inputs if m.group(1) == "X" else self.outputs
        idx = int(m.group(2))
        if idx in table:
            raise self.error(line, f"{name} is declared twice (first on line {table[idx]})")
        table[idx] = line

    def _check_declarations(self) -> None:
        for kind, table in (("X", self.inputs), ("Y", self.outputs)):
            for expected, idx in enumerate(sorted(table)):
                if idx != expected:
                    raise self.error(table[idx], f"{kind}_{idx} declared but {kind}_{expected} is missing")

    def _to_property(self, dnf: list[list[_Atom]], name: str) -> Property:
        n_in, n_out = len(self.inputs), len(self.outputs)
        regions: list[tuple[Box, list[HalfSpaces]]] = []
        by_box: dict[bytes, int] = {}  # exact bounds -> index in regions (linear-time grouping)
        for conj in dnf:
            lo = np.full(n_in, -np.inf)
            hi = np.full(n_in, np.inf)
            lo_line: dict[int, int] = {}
            hi_line: dict[int, int] = {}
            rows: list[np.ndarray] = []
            rhs: list[float] = []
            feasible = True
            for atom in conj:
                terms_all = [(v, a) for v, a in atom.expr.coef.items() if a]  # a 0 * X_i is no term
                kinds = {v[0] for v, _ in terms_all}
                if not kinds:
                    if atom.expr.const > 0:  # constant atom "c <= 0" that is false
                        feasible = False
                    continue
                if kinds == {"X", "Y"}:
                    raise self.error(atom.line, "a constraint mixing inputs and outputs is not supported")
                if kinds == {"X"}:
                    terms = [(v[1], a) for v, a in terms_all]
                    if len(terms) != 1:
                        raise self.error(
                            atom.line, "only box constraints on inputs are supported (one X_i per atom)"
                        )
                    i, c = terms[0]
                    # to the nearest float: a decimal bound is the float written as it (format_vnnlib's
                    # round trip), and the runtime sees float32 inputs, which that rounding keeps
                    const = atom.expr.const
                    bound = _as_float(-const if c == 1 else const if c == -1 else -const / c)
                    if not np.isfinite(bound):
                        raise self.error(atom.line, f"the bound on X_{i} is not finite")
                    if c.numerator > 0 and bound < hi[i]:
                        hi[i], hi_line[i] = bound, atom.line
                    elif c.numerator < 0 and bound > lo[i]:
                        lo[i], lo_line[i] = bound, atom.line
                else:
                    row = np.zeros(n_out)
                    for v, a in terms_all:
                        row[v[1]] += float(a)
                    rows.append(row)
                    rhs.append(float(-atom.expr.const))
            if not feasible:
                continue
            for i in range(n_in):
                if not (np.isfinite(lo[i]) and np.isfinite(hi[i])):
                    side = "lower" if not np.isfinite(lo[i]) else "upper"
                    raise self.error(
                        self.inputs[i], f"X_{i} has no {side} bound: every input needs a finite range"
                    )
                if lo[i] > hi[i]:
                    raise self.error(
                        max(lo_line.get(i, 0), hi_line.get(i, 0)) or None,
                        f"X_{i} has lower bound {float(lo[i])!r} > upper bound {float(hi[i])!r}",
                    )
            box = Box(lo, hi)
            A = np.array(rows).reshape(len(rows), n_out)
            if not (np.all(np.isfinite(A)) and np.all(np.isfinite(rhs))):
                raise self.error(conj[0].line if conj else None, "an output constraint is not finite")
            hs = HalfSpaces(A, np.array(rhs))
            key = (lo + 0.0).tobytes() + (hi + 0.0).tobytes()  # + 0.0: -0.0 and 0.0 are one bound
            if key in by_box:
                regions[by_box[key]][1].append(hs)
            else:
                by_box[key] = len(regions)
                regions.append((box, [hs]))
        if not regions:
            raise self.error(None, "the asserted formula is unsatisfiable (no case survives)")
        return Property(name, tuple(Region(b, tuple(p)) for b, p in regions), n_out, source=self.path)


def _as_float(value: Fraction) -> float:
    """``value`` rounded to the nearest float (infinite beyond the float range)."""
    try:
        return float(value)
    except OverflowError:
        return float("inf") if value > 0 else float("-inf")


def read_vnnlib(path: str | Path, name: str | None = None) -> Property:
    """Parse a VNN-LIB file into a Property (name defaults to the file stem)."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_TEXT_BYTES + 1)
        if path.suffix.lower() == ".gz":
            raw = _gunzip(raw, path)
        if len(raw) > MAX_TEXT_BYTES:
            raise PropertyParseError(path, f"larger than {MAX_TEXT_BYTES >> 20} MiB of text")
        text = raw.decode("utf-8-sig")  # a UTF-8 byte-order mark is not part of the formula
    except zlib.error:
        raise PropertyParseError(path, "damaged gzip data (cannot decompress)") from None
    except (OSError, UnicodeDecodeError, EOFError) as exc:
        raise PropertyParseError(path, f"cannot read file ({exc.__class__.__name__})") from None
    stem = path.name
    for suffix in (".gz", ".vnnlib"):
        if stem.lower().endswith(suffix):
            stem = stem[: -len(suffix)]
    return parse_vnnlib(text, name or stem, source=str(path))


def _gunzip(raw: bytes, path: Path) -> bytes:
    """The decompressed bytes, stopping past ``MAX_TEXT_BYTES`` (a 600 KB file may inflate to 600 MB)."""
    out, total = [], 0
    while raw:
        d = zlib.decompressobj(wbits=31)  # one gzip member (``gzip`` files may hold several)
        chunk = d.decompress(raw, MAX_TEXT_BYTES + 1 - total)
        out.append(chunk)
        total += len(chunk)
        if total > MAX_TEXT_BYTES or d.unconsumed_tail:
            raise PropertyParseError(path, f"decompresses to more than {MAX_TEXT_BYTES >> 20} MiB of text")
        if not d.eof:
            raise EOFError("compressed file ended before the end-of-stream marker")
        raw = d.unused_data
    return b"".join(out)


def parse_vnnlib(text: str, name: str = "property", source: str = "<string>") -> Property:
    """Parse VNN-LIB text into a Property; errors name ``source`` and the line.

    The cyclic garbage collector is paused meanwhile: its scans of the parse's millions of small objects
    cost a large share of it (benchmarks/README.md).
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        return _Reader(text, source).read(name)
    finally:
        if enabled:
            gc.enable()


def _num(v: float) -> str:
    return repr(float(v))


def _row_atom(row: np.ndarray, b: float) -> str:
    nz = [(j, float(a)) for j, a in enumerate(row) if a != 0.0]
    if len(nz) == 2 and b == 0.0 and sorted(a for _, a in nz) == [-1.0, 1.0]:
        pos = next(j for j, a in nz if a == 1.0)
        neg = next(j for j, a in nz if a == -1.0)
        return f"(<= Y_{pos} Y_{neg})"
    if len(nz) == 1 and nz[0][1] == 1.0:
        return f"(<= Y_{nz[0][0]} {_num(b)})"
    if len(nz) == 1 and nz[0][1] == -1.0:
        return f"(>= Y_{nz[0][0]} {_num(-b)})"
    if not nz:
        return f"(<= 0.0 {_num(b)})"
    terms = " ".join(f"(* {_num(a)} Y_{j})" for j, a in nz)
    return f"(<= (+ {terms}) {_num(b)})"


def _poly_atoms(hs: HalfSpaces) -> str:
    return " ".join(_row_atom(r, b) for r, b in zip(hs.A, hs.b))


def _box_atoms(box: Box) -> list[str]:
    atoms = []
    for i, (lo, hi) in enumerate(zip(box.lo, box.hi)):
        atoms.append(f"(<= X_{i} {_num(hi)})")
        atoms.append(f"(>= X_{i} {_num(lo)})")
    return atoms


def format_vnnlib(prop: Property) -> str:
    """VNN-LIB text for a Property; ``parse_vnnlib(format_vnnlib(p))`` gives the same property."""
    lines = [f"; {prop.name}: the asserted formula is the UNSAFE set (sat = property violated)"]
    lines += [f"(declare-const X_{i} Real)" for i in range(prop.n_inputs)]
    lines += [f"(declare-const Y_{j} Real)" for j in range(prop.n_outputs)]
    lines.append("")
    if len(prop.regions) == 1:
        region = prop.regions[0]
        lines += [f"(assert {a})" for a in _box_atoms(region.box)]
        lines.append("")
        polys = region.unsafe
        if len(polys) == 1:
            lines += [f"(assert {_row_atom(r, b)})" for r, b in zip(polys[0].A, polys[0].b)] or [
                "(assert true)"
            ]
        else:
            lines.append("(assert (or")
            lines += [f"    (and {_poly_atoms(hs)})" for hs in polys]
            lines.append("))")
    else:
        lines.append("(assert (or")
        for region in prop.regions:
            box = " ".join(_box_atoms(region.box))
            lines += [f"    (and {box} {_poly_atoms(hs)})" for hs in region.unsafe]
        lines.append("))")
    return "\n".join(lines) + "\n"
