"""`hil faults`: the fault library (--list) and the fault-to-reaction matrix in virtual time."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub) -> None:
    from hil.tools.fault_matrix import SITUATIONS

    p = sub.add_parser(
        "faults",
        help="fault-to-reaction matrix: every fault kind x situations, detection, reaction and safety criteria",
    )
    p.add_argument("--list", action="store_true", help="list the fault kinds, their targets, values and units")
    p.add_argument("--out", default="out/faults", help="output directory (matrix.md, .csv, .json, .png, traces)")
    p.add_argument(
        "--kind", action="append", default=None, help="only these rows (repeatable): a fault kind, 'none', or a bus row"
    )
    p.add_argument("--situation", action="append", default=None, choices=list(SITUATIONS), help="only these")
    p.add_argument("--workers", type=int, default=2, help="cells run in parallel processes")
    p.add_argument(
        "--tcu", choices=("stub", "c"), default="stub", help="the TCU judged: the Python stub or the C reference TCU"
    )
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from plant.faults import kind_of, table_text

    if args.list:
        print(table_text())
        return 0
    from hil.tools.fault_matrix import BUS_ROWS, KILLED_PLANT, run_matrix

    kinds = None
    if args.kind:
        kinds = [k if k in ("none", KILLED_PLANT) or k in BUS_ROWS else kind_of(k).name.lower() for k in args.kind]
    tcu_lib = None
    if args.tcu == "c":
        from hil.tools.firmware_build import build_firmware

        tcu_lib = build_firmware().library
    out = Path(args.out)
    rows = run_matrix(out, kinds, args.situation, args.workers, tcu_lib)
    print((out / "matrix.md").read_text())
    print(f"wrote {out / 'matrix.md'}, matrix.csv, matrix.json, matrix.png", file=sys.stderr)
    return 0 if all(r["passed"] for r in rows) else 1
