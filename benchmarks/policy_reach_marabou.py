"""The policy-like nets of ``policy_reach.py`` given to Marabou (a peer, in a Python of its own): one process
per instance, the same nets, properties and timeout; prints decided / violated / undecided per instance.

Run: ``python benchmarks/policy_reach_marabou.py --python /path/to/venv/bin/python [--nets 6] [--timeout 60]``
where that Python has ``maraboupy`` (``pip install maraboupy==2.0.0 numpy onnx onnxruntime``). Marabou
proves the real-arithmetic network; colonverify's figures for the same instances: ``policy_reach.py``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from policy_reach import random_net  # noqa: E402

from colonverify.loaders.onnx import save_onnx  # noqa: E402
from colonverify.properties import load_properties  # noqa: E402

RUN_ONE = """
import json, sys, time, warnings
warnings.filterwarnings("ignore")
from maraboupy import Marabou
inst = json.load(open(sys.argv[1]))
net = Marabou.read_onnx(inst["onnx"])
x, y = net.inputVars[0].flatten(), net.outputVars[0].flatten()
for k, (lo, hi) in enumerate(zip(inst["lo"], inst["hi"])):
    net.setLowerBound(int(x[k]), lo)
    net.setUpperBound(int(x[k]), hi)
for row, b in zip(inst["A"], inst["b"]):  # the unsafe polytope A y <= b
    used = [(int(y[j]), c) for j, c in enumerate(row) if c != 0]
    net.addInequality([v for v, _ in used], [c for _, c in used], b)
t = time.time()
options = Marabou.createOptions(timeoutInSeconds=int(sys.argv[2]), verbosity=0)
result, _, _ = net.solve(options=options, verbose=False)
print(json.dumps({"result": result.lower(), "seconds": round(time.time() - t, 2)}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--python", required=True, help="a Python with maraboupy installed")
    ap.add_argument("--nets", type=int, default=6)
    ap.add_argument("--timeout", type=int, default=60)
    ap.add_argument("--sizes", default="16,64,64,64,5")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    props = [p for _, p in load_properties(None, sizes[0])]
    decided = total = 0
    with tempfile.TemporaryDirectory() as tmp:
        script = Path(tmp) / "run_one.py"
        script.write_text(RUN_ONE)
        for seed in range(args.nets):
            onnx_path = Path(tmp) / f"policy_{seed}.onnx"
            save_onnx(random_net(sizes, seed), onnx_path)
            for prop in props:
                (region,) = prop.regions
                (hs,) = region.unsafe
                inst = Path(tmp) / "inst.json"
                inst.write_text(json.dumps({
                    "onnx": str(onnx_path), "lo": region.box.lo.tolist(), "hi": region.box.hi.tolist(),
                    "A": hs.A.tolist(), "b": hs.b.tolist(),
                }))  # fmt: skip
                t = time.perf_counter()
                try:
                    out = subprocess.run(
                        [args.python, str(script), str(inst), str(args.timeout)], capture_output=True,
                        text=True, timeout=args.timeout + 30,
                    )  # fmt: skip
                    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("{")]
                    result = json.loads(lines[-1])["result"] if lines else "error"
                except subprocess.TimeoutExpired:
                    result = "killed"
                seconds = time.perf_counter() - t
                total += 1
                decided += result in ("sat", "unsat")
                print(f"net {seed} {prop.name:<12} {result:<8} {seconds:6.2f} s", flush=True)
    print(f"Marabou, {args.sizes} x {len(props)} properties, {args.nets} nets, {args.timeout} s: "
          f"decided {decided}/{total}")  # fmt: skip


if __name__ == "__main__":
    main()
