"""`hil envelope`: the up-shift at the corners of the plant's variation, the TCU learning (hil/tools/envelope.py)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub) -> None:
    from hil.tools.envelope import CORNERS

    e = sub.add_parser(
        "envelope",
        help="the up-shift at each corner (touch point, friction, oil temperature, wear): learning run, adapted run",
    )
    e.add_argument("--out", default="out/envelope", help="output directory (envelope.md, envelope.json, traces)")
    e.add_argument("--corner", action="append", choices=list(CORNERS), help="only these corners (repeatable)")
    e.add_argument("--workers", type=int, default=2, help="corners run in parallel processes")
    e.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from hil.tools.envelope import run_envelope

    rows = run_envelope(Path(args.out), args.corner, args.workers)
    print((Path(args.out) / "envelope.md").read_text())
    ok = all(
        r["adapted_run"]["acceptance"]["passed"] and r["learning_run"]["passed_after_adaptation_shifts"] for r in rows
    )
    return 0 if ok else 1
