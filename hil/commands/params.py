"""`hil params`: every plant parameter with its value, unit, allowed range, source tag and source."""

from __future__ import annotations

import argparse

from hil.commands.common import add_set_argument


def register(sub) -> None:
    p = sub.add_parser(
        "params",
        help="list the plant parameters: value, unit, allowed range, source (checked like hil run)",
        description="Tags: Q stated by a source, C computed, E estimate (reason given), S emulator setting.",
    )
    p.add_argument("--params", default="detailed", help="parameter file: detailed, ideal or a TOML path")
    add_set_argument(p)
    p.add_argument("--markdown", action="store_true", help="a Markdown table (for docs)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from plant.param_schema import SCHEMA
    from plant.params import _flatten, load_params

    flat = _flatten(load_params(args.params, tuple(args.set)))
    rows = [(k, repr(flat[k]), s.unit, s.range_text(), s.tag, s.source) for k, s in SCHEMA.items()]
    if args.markdown:
        print("| key | value | unit | allowed | tag | source |\n|---|---|---|---|---|---|")
        for r in rows:
            print("| " + " | ".join(x.replace("|", "\\|") for x in r) + " |")
        return 0
    width = max(len(r[0]) for r in rows)
    for key, value, unit, allowed, tag, source in rows:
        print(f"{key:<{width}}  {value:>14} {unit:<10} [{allowed}]  {tag}: {source}")
    return 0
