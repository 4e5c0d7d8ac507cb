"""A/B of the plant's step: a baseline commit against the working tree, both compiled, in one run on one machine.

    python3 -m hil.tools.bench_ab [REV] [--rounds N] [--profile]     # REV: the baseline (default HEAD~1)

Each side is built into its own directory (a git worktree of REV, and this checkout, each `pip install --target`),
so both run compiled side by side. The load is the plant alone stepping through the up-shift's recorded TCU
commands (20 s at 1 ms), the same for both, each side doing what its node asks of it (a plant that writes its
outputs in groups writes those of the frames due, on its node's schedule; an older one every output); rounds
alternate A, B / B, A so a drift of the machine's speed hits both. The figure is each side's best round (the
least disturbed, as timeit takes its minimum) and their ratio.
`--profile` also samples each side under `perf record` (call graphs from DWARF) and splits its step into the
sub-models (the hydraulics, the mechanics, the output table, ...): each one's share of Plant.step's samples
times that side's best time per step.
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
reps = int(sys.argv[2]) if len(sys.argv) > 2 else 1
groups = None
if hasattr(pm, "OUTPUT_GROUP_OF"):  # a plant asked for the outputs of the frames due: its node's schedule
    from hil.can.virtual_bus import VirtualBus, VirtualCanHub
    from hil.runtime.wiring import plant_node
    with VirtualBus(VirtualCanHub()) as bus:
        schedule = plant_node(Contract.load(), bus, Plant("detailed", "upshift"), 1000, 0).output_schedule
    groups = [schedule[(i + 1) % len(schedule)] for i in range(n)]  # step i is the node's tick i + 1
none = frozenset()
gc.disable()
dt = 0.0
for _ in range(reps):
    plant = Plant("detailed", "upshift")
    t0 = time.perf_counter()
    if groups is None:  # a plant that writes every output each step (what its node did)
        for i in range(n):
            plant.step(float(ts[i]), inputs[i])
    else:
        for i in range(n):
            plant.step(float(ts[i]), inputs[i], none, groups[i])
    dt += time.perf_counter() - t0
print(json.dumps({"us_per_step": dt / n / reps * 1e6, "compiled": pm.__file__.endswith(".so")}))
"""


def _install(src: Path, target: Path) -> None:
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(src)],
        check=True,
        capture_output=True,
    )


#: the plant's sub-models as Plant.step calls them (mypyc's C names: CPyDef_<module>___<class>___<method>)
SUBMODELS = {
    "hydraulics": "plant___model___Plant____hydraulics",
    "mechanics": "plant___model___Plant____mechanics",
    "output_table": "plant___model___Plant____outputs",
    "linings": "plant___model___Plant____update_linings",
    "couple_links": "plant___model___Plant____couple_links",
    "commands": "plant___model___Plant____command",
    "oil": "plant___oil___Oil___step",
    "gearbox_case": "plant___gearbox_thermal___GearboxCase___step",
}
_STEP = "plant___model___Plant___step"


def _profile(side: Path, trace: Path, us_per_step: float, reps: int = 10) -> dict[str, float]:
    """us per step of each sub-model on one side: its share of Plant.step's samples (with its callees) under
    `perf record`, times the side's time per step; {} without perf."""
    import re
    import shutil

    perf = shutil.which("perf")
    if perf is None:
        return {}
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "perf.data"
        subprocess.run(
            [perf, "record", "-q", "-F", "2000", "--call-graph", "dwarf,8192", "-o", str(data), "--"]
            + [sys.executable, "-P", "-c", MEASURE, str(trace), str(reps)],
            env={"PYTHONPATH": str(side), "PATH": "/usr/bin:/bin"},
            capture_output=True,
            check=True,
            cwd=tmp,
        )
        rep = subprocess.run(
            [perf, "report", "-i", str(data), "--children", "--sort", "symbol", "--stdio", "-g", "none"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
    share: dict[str, float] = {}
    for line in rep.splitlines():
        m = re.match(r"\s*([\d.]+)%\s+[\d.]+%\s+\[\.\]\s+CPyDef_(\S+)", line)
        if m:
            share.setdefault(m.group(2), float(m.group(1)))
    step = share.get(_STEP)
    if not step:
        return {}
    out = {name: round(share.get(sym, 0.0) / step * us_per_step, 2) for name, sym in SUBMODELS.items()}
    out["rest"] = round(us_per_step - sum(out.values()), 2)
    return out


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
    ap.add_argument("--profile", action="store_true", help="and each side's step split into its sub-models (perf)")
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
            profile = (
                {side: _profile(work / side, trace, min(rounds[side])) for side in ("A", "B")} if args.profile else {}
            )
        finally:
            subprocess.run(["git", "-C", str(root), "worktree", "remove", "--force", str(tree)], check=False)
    a, b = min(rounds["A"]), min(rounds["B"])
    res = {"baseline": args.rev, "rounds_us_per_step": rounds, "best_A_us": a, "best_B_us": b}
    if profile:
        res["submodels_us_per_step"] = profile
    print(json.dumps(res))
    print(f"plant step: {args.rev} {a:.2f} us, working tree {b:.2f} us: {a / b:.2f}x")
    for name in profile.get("A", {}):
        print(f"  {name:14s} {profile['A'][name]:6.2f} -> {profile['B'].get(name, float('nan')):6.2f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
