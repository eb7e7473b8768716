"""Run verification engines over a CSV of instances and print solved / correct / wrong / time per engine.

The CSV rows are ``onnx,vnnlib[,timeout[,expected]]`` (VNN-COMP ``instances.csv``, no header) or a file
with a header containing ``onnx``, ``vnnlib`` and ``expected`` (e.g. ``expected.csv``); relative paths are
resolved against the CSV's folder. ``expected`` is ``sat`` / ``unsat`` (``violated`` / ``holds`` accepted).

    python benchmarks/run.py ../shared/benchmarks/acasxu/expected.csv --engines milp,split --timeout 30
    python benchmarks/run.py ../shared/benchmarks/test/expected.csv --engines milp,smt,split
    python benchmarks/run.py ../shared/benchmarks/acasxu/expected.csv --engines split,milp --timeout 116 \
        --engine-timeout milp=30 --every 2 --offset 0 --out out/acas_0.csv     # shard 0 of 2 (and 1)
    python benchmarks/run.py ../shared/benchmarks/acasxu/expected.csv --summary out/acas_0.csv out/acas_1.csv

Every engine runs in this process, one instance at a time, so the seconds are comparable; each row of
``--out`` records the verdict, seconds and the work counters of ``Stats``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one BLAS thread per process, as the CLI uses

import argparse  # noqa: E402
import csv  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from colonverify.engines import METHODS  # noqa: E402
from colonverify.loaders import load_model  # noqa: E402
from colonverify.properties import load_property  # noqa: E402
from colonverify.verify import VerifyOptions, verify  # noqa: E402

ALIASES = {"violated": "sat", "holds": "unsat"}


def read_instances(path: Path) -> list[dict]:
    """Rows with absolute ``onnx``/``vnnlib`` paths, ``timeout`` (or None) and ``expected`` (or None)."""
    with open(path, newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].startswith("#")]
    header = [c.strip() for c in rows[0]]
    if "onnx" in header and "vnnlib" in header:
        idx = {name: header.index(name) for name in header}
        body = rows[1:]
    else:
        idx = {"onnx": 0, "vnnlib": 1, "timeout": 2}
        body = rows
    out = []
    for r in body:

        def col(name: str, r: list[str] = r) -> str | None:
            i = idx.get(name)
            return r[i].strip() if i is not None and i < len(r) and r[i].strip() else None

        expected = col("expected")
        timeout = col("timeout") or col("timeout_s")
        out.append(
            {
                "onnx": (path.parent / col("onnx")).resolve(),
                "vnnlib": (path.parent / col("vnnlib")).resolve(),
                "timeout": float(timeout) if timeout else None,
                "expected": ALIASES.get(expected, expected) if expected else None,
            }
        )
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns 1 if any engine gave a wrong answer."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("csv", type=Path)
    ap.add_argument("--engines", default="milp,split", help=f"comma-separated: {', '.join(METHODS)}")
    ap.add_argument(
        "--timeout", type=float, default=30.0, help="seconds per instance (capped by the CSV's timeout)"
    )
    ap.add_argument("--limit", type=int, default=None, help="only the first N instances")
    ap.add_argument("--every", type=int, default=1, help="only every k-th instance (a spread-out subset)")
    ap.add_argument("--offset", type=int, default=0, help="start at instance k (with --every: shard k of N)")
    ap.add_argument("--out", type=Path, default=None, help="per-instance CSV of results")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--engine-timeout", action="append", default=[], metavar="ENGINE=S",
        help="cap one engine's seconds per instance (repeatable), e.g. milp=30",
    )  # fmt: skip
    ap.add_argument(
        "--summary", type=Path, nargs="+", default=None, metavar="RESULTS",
        help="no run: merge per-instance CSVs written by --out (e.g. shards) and print the tables",
    )  # fmt: skip
    args = ap.parse_args(argv)
    if args.summary or not args.csv.is_file():
        missing = [str(p) for p in [args.csv, *(args.summary or [])] if not p.is_file()]
        if missing:
            print(f"error: {missing[0]}: no such file", file=sys.stderr)
            return 2
    if args.summary:
        return print_summary(args.csv, args.summary)
    caps = {}
    for item in args.engine_timeout:
        name, _, secs = item.partition("=")
        try:
            caps[name.strip()] = float(secs)
        except ValueError:
            print(f"error: --engine-timeout wants ENGINE=SECONDS, got {item!r}", file=sys.stderr)
            return 2

    instances = read_instances(args.csv)[args.offset :: args.every][: args.limit]
    engines = [e.strip() for e in args.engines.split(",") if e.strip()]
    unknown = [e for e in engines if e not in METHODS]
    if unknown:
        print(
            f"error: --engines: unknown {', '.join(unknown)} (choose from {', '.join(METHODS)})",
            file=sys.stderr,
        )
        return 2
    rows = []
    for k, inst in enumerate(instances, 1):
        model = load_model(inst["onnx"])
        prop = load_property(inst["vnnlib"])
        timeout = min(args.timeout, inst["timeout"]) if inst["timeout"] else args.timeout
        for engine in engines:
            t0 = time.perf_counter()
            secs = min(timeout, caps.get(engine, timeout))
            v = verify(model, prop, VerifyOptions(method=engine, timeout=secs, seed=args.seed))
            wall = time.perf_counter() - t0
            result = v.status.value
            correct = (
                None
                if inst["expected"] is None or result not in ("sat", "unsat")
                else result == inst["expected"]
            )
            rows.append(
                {
                    "engine": engine,
                    "onnx": inst["onnx"].name,
                    "vnnlib": inst["vnnlib"].name,
                    "expected": inst["expected"] or "",
                    "result": result,
                    "correct": "" if correct is None else int(correct),
                    "seconds": round(wall, 3),
                    "timeout": secs,
                    "boxes": v.stats.boxes,
                    "bound_evals": v.stats.bound_evals,
                    "solver_calls": v.stats.solver_calls,
                    "nodes": v.stats.nodes,
                    "method": v.method,
                }
            )
            mark = {True: "ok", False: "WRONG", None: "-"}[correct]
            print(
                f"[{k}/{len(instances)}] {engine:5s} {inst['onnx'].name} {inst['vnnlib'].name}: "
                f"{result} ({mark}) {wall:.2f}s",
                file=sys.stderr,
                flush=True,
            )
    if args.out:
        with open(args.out, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    print(summary(rows, engines, len(instances)))
    return 1 if any(r["correct"] == 0 for r in rows) else 0


def print_summary(instances_csv: Path, results: list[Path]) -> int:
    """Tables of merged ``--out`` files, plus the published tool times if ``instances_csv`` has them.

    VNN-COMP result files such as ``acasxu/expected.csv`` carry one ``<tool>_s`` column per tool (empty
    where it did not solve the instance); their totals are printed beside ours for comparison.
    """
    rows: list[dict] = []
    for path in results:
        with open(path, newline="") as fh:
            rows.extend(csv.DictReader(fh))
    for r in rows:
        r["seconds"] = float(r["seconds"])
        r["correct"] = int(r["correct"]) if r["correct"] != "" else None
    engines = list(dict.fromkeys(r["engine"] for r in rows))
    n = len({(r["onnx"], r["vnnlib"]) for r in rows})
    print(summary(rows, engines, n))
    with open(instances_csv, newline="") as fh:
        published = list(csv.DictReader(fh))
    tools = [c for c in (published[0] if published else {}) if c.endswith("_s") and c != "timeout_s"]
    if tools:
        print("\n| published tool (their machines) | solved | total s | median s (solved) |")
        print("|---|---|---|---|")
        for tool in tools:
            times = [float(r[tool]) for r in published if r.get(tool, "").strip()]
            med = statistics.median(times) if times else float("nan")
            print(f"| {tool[:-2]} | {len(times)} | {sum(times):.1f} | {med:.2f} |")
    return 1 if any(r["correct"] == 0 for r in rows) else 0


def summary(rows: list[dict], engines: list[str], n: int) -> str:
    """A Markdown table: per engine solved, correct, wrong, timeouts/unknowns, total and median seconds."""
    lines = [
        f"instances: {n}",
        "",
        "| engine | solved | correct | wrong | timeout/unknown | total s | median s (solved) |",
        "|---|---|---|---|---|---|---|",
    ]
    for engine in engines:
        mine = [r for r in rows if r["engine"] == engine]
        solved = [r for r in mine if r["result"] in ("sat", "unsat")]
        correct = sum(1 for r in solved if r["correct"] == 1)
        wrong = sum(1 for r in solved if r["correct"] == 0)
        total = sum(r["seconds"] for r in mine)
        med = statistics.median(r["seconds"] for r in solved) if solved else float("nan")
        lines.append(
            f"| {engine} | {len(solved)} | {correct} | {wrong} | {len(mine) - len(solved)} "
            f"| {total:.1f} | {med:.2f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
