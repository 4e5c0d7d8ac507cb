"""`hil tcu-cal`: every key of the TCU stub's calibration with its value, unit, allowed range, source tag and source
(tcu_stub/cal_schema.py), checked as `hil run` and `hil tcu` check it."""

from __future__ import annotations

import argparse


def register(sub) -> None:
    p = sub.add_parser(
        "tcu-cal",
        help="list the TCU stub's calibration: value, unit, allowed range, source (checked like hil run)",
        description="Tags: Q stated by a source, C computed, E estimate or tuned, S a setting.",
    )
    p.add_argument("--cal", default=None, metavar="FILE", help="a calibration file (default tcu_stub/params.toml)")
    p.add_argument(
        "--tcu-set",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="change one key, as `hil run --tcu-set` does (repeatable)",
    )
    p.add_argument("--markdown", action="store_true", help="a Markdown table (for docs)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from tcu_stub.cal_schema import SCHEMA
    from tcu_stub.calibration import load_calibration

    cal = asdict(load_calibration(args.cal, tuple(args.tcu_set)))
    rows = []
    for key, spec in SCHEMA.items():
        section, name = key.split(".")
        rows.append((key, repr(cal[section][name]), spec.unit, spec.range_text(), spec.tag, spec.source))
    if args.markdown:
        print("| key | value | unit | allowed | tag | source |\n|---|---|---|---|---|---|")
        for r in rows:
            print("| " + " | ".join(x.replace("|", "\\|") for x in r) + " |")
        return 0
    width = max(len(r[0]) for r in rows)
    for key, value, unit, allowed, tag, source in rows:
        print(f"{key:<{width}}  {value:>14} {unit:<10} [{allowed}]  {tag}: {source}")
    return 0
