"""`hil validate`: every figure the model claims, measured, against its source (hil/tools/validation.py)."""

from __future__ import annotations

import argparse


def register(sub) -> None:
    from hil.tools.validation import FIGURES

    p = sub.add_parser(
        "validate",
        help="measure every figure the model claims against its source (docs/validation.md)",
        description="Runs shipped scenarios in virtual time and the plant's parts alone; writes validation.md/json.",
    )
    p.add_argument("--out", default="out/validation", help="output directory")
    p.add_argument("--figure", action="append", choices=sorted(FIGURES), help="only these figures (repeatable)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    from hil.tools.validation import markdown, validate

    rows = validate(Path(args.out), args.figure)
    print(markdown(rows), end="")
    print(f"wrote {Path(args.out) / 'validation.md'}")
    return 0 if all(r.ok for r in rows) else 1
