"""A/B of the plant's step: a baseline commit against the working tree, both compiled, in one run on one machine.

    python3 -m hil.tools.bench_ab [REV] [--rounds N]     # REV: the baseline (default HEAD~1)

Each side is built into its own directory (a git worktree of REV, and this checkout, each `pip install --target`),
so both run compiled side by side. The load is the plant alone stepping through the up-shift's recorded TCU
commands (20 s at 1 ms), the same for both; rounds alternate A, B / B, A so a drift of the machine's speed hits
both. The figure is each side's best round (the least disturbed, as timeit takes its minimum) and their ratio.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

#: run in a fresh interpreter with one side on its path: prints {"us_per_step": ..., "compiled": ...}
MEASURE = r"""
import gc, json, sys, time
import numpy as np
from hil.can.contract import Contract
from hil.traces.reader import decode_trace, read_candump
from plant.model import Plant
import plant.model as pm
dec = decode_trace(Contract.load(), read_candump(sys.argv[1]))
n = 20000
ts = (np.arange(n) + 1) * 1e-3
cols = {}
for msg, names in (("TCU_ClutchCmd", ("S_CCV1", "S_CCV2")), ("TCU_GearCmd", ("S_GA1", "S_GA2", "S_GA3", "S_GA4"))):
    m = dec[msg]
    idx = np.clip(np.searchsorted(m["t"], ts) - 1, 0, len(m["t"]) - 1)
    for name in names:
        cols[name] = m[name][idx].tolist()
inputs = [{k: v[i] for k, v in cols.items()} for i in range(n)]
plant = Plant("detailed", "upshift")
gc.disable()
t0 = time.perf_counter()
for i in range(n):
    plant.step(float(ts[i]), inputs[i])
dt = time.perf_counter() - t0
print(json.dumps({"us_per_step": dt / n * 1e6, "compiled": pm.__file__.endswith(".so")}))
"""


def _install(src: Path, target: Path) -> None:
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(src)],
        check=True,
        capture_output=True,
    )


def _measure(side: Path, trace: Path) -> dict:
    r = subprocess.run(
        [sys.executable, "-P", "-c", MEASURE, str(trace)],
        env={"PYTHONPATH": str(side), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        cwd=tempfile.gettempdir(),
    )
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python3 -m hil.tools.bench_ab", description=__doc__.split("\n\n")[0])
    ap.add_argument("rev", nargs="?", default="HEAD~1", help="the baseline commit (default HEAD~1)")
    ap.add_argument("--rounds", type=int, default=10)
    args = ap.parse_args(argv)
    root = Path(__file__).resolve().parents[2]
    with tempfile.TemporaryDirectory(prefix="bench-ab-") as tmp:
        work = Path(tmp)
        tree = work / "baseline"
        subprocess.run(["git", "-C", str(root), "worktree", "add", "-q", "--detach", str(tree), args.rev], check=True)
        try:
            print(f"building {args.rev} and the working tree (compiled) ...", file=sys.stderr)
            _install(tree, work / "A")
            _install(root, work / "B")
            from hil.runtime.run_spec import RunSpec
            from hil.runtime.session import run_in_virtual_time

            run_in_virtual_time(RunSpec("upshift", work / "run", plots=False, duration=21.0))  # the commands
            trace = work / "run" / "trace.log"
            rounds: dict[str, list[float]] = {"A": [], "B": []}
            for k in range(args.rounds):
                for side in ("A", "B") if k % 2 == 0 else ("B", "A"):
                    got = _measure(work / side, trace)
                    if not got["compiled"]:
                        raise RuntimeError(f"side {side} did not run compiled")
                    rounds[side].append(round(got["us_per_step"], 2))
        finally:
            subprocess.run(["git", "-C", str(root), "worktree", "remove", "--force", str(tree)], check=False)
    a, b = min(rounds["A"]), min(rounds["B"])
    print(json.dumps({"baseline": args.rev, "rounds_us_per_step": rounds, "best_A_us": a, "best_B_us": b}))
    print(f"plant step: {args.rev} {a:.2f} us, working tree {b:.2f} us: {a / b:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
