"""`hil dbc values [--check]`: regenerate dbc/values.py (the DBC's value tables as enums), or check it."""

from __future__ import annotations

import argparse
import sys


def register(sub) -> None:
    d = sub.add_parser("dbc", help="generated code from the DBC: dbc/values.py (value tables as enums)")
    dsub = d.add_subparsers(dest="action", required=True)
    v = dsub.add_parser("values", help="write dbc/values.py from the DBC's VAL_ tables")
    v.add_argument("--dbc", default=None, help="DBC file (default dbc/dct.dbc)")
    v.add_argument("--check", action="store_true", help="only check: exit 1 when dbc/values.py is out of date")
    v.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    import cantools

    from hil.can.contract import DEFAULT_DBC
    from hil.tools.dbc_values import OUTPUT, render, write

    path = Path(args.dbc) if args.dbc else DEFAULT_DBC
    db = cantools.database.load_file(str(path), strict=True)  # not Contract.load: it checks against the file
    assert isinstance(db, cantools.database.can.Database), path  # a .dbc file: a CAN database
    source = path.name if args.dbc else "dbc/dct.dbc"
    if args.check:
        current = OUTPUT.read_text() if OUTPUT.exists() else ""
        if current != render(db, source):
            print(f"hil dbc: {OUTPUT} is out of date with {path}: run `hil dbc values`", file=sys.stderr)
            return 1
        print(f"{OUTPUT} is up to date")
        return 0
    print(f"{'wrote' if write(db, source) else 'unchanged:'} {OUTPUT}")
    return 0
