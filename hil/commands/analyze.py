"""`hil analyze`: timing, E2E, bus load, shift KPIs and the verdict from a trace."""

from __future__ import annotations

import argparse
import json


def register(sub) -> None:
    a = sub.add_parser("analyze", help="analyse a candump trace: timing, E2E, bus load, shift KPIs")
    a.add_argument("trace")
    a.add_argument("--dbc", default=None)
    a.add_argument("--bitrate", type=int, default=None)
    a.add_argument("--json", action="store_true", help="machine-readable output")
    a.add_argument("--plots", default=None, metavar="DIR", help="write figure 9/10 style PNGs here")
    a.add_argument("--signal", nargs="*", default=None, help="also plot these signals")
    a.add_argument(
        "--export", default=None, metavar="FILE.csv", help="export decoded signals: .csv, .parquet or .mf4 (MDF4)"
    )
    a.add_argument("--speed", type=float, default=1.0, help="speed factor the trace was recorded at (hil --speed)")
    a.add_argument(
        "--scenario",
        default=None,
        help="judge against this scenario's [acceptance] (default: the one the trace names; none: only the checks "
        "every run must pass); exit code 1 when the verdict fails",
    )
    a.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from hil.analysis.analyze import analyze, print_summary

    res = analyze(
        args.trace,
        args.dbc,
        bitrate=args.bitrate,
        plots_dir=args.plots,
        signals=args.signal,
        export=args.export,
        speed=args.speed,
        scenario=args.scenario,
    )
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print_summary(res)
    return 0 if res["verdict"]["passed"] else 1
