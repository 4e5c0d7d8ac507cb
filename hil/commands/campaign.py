"""`hil campaign FILE.toml`: scenarios x variants x faults x seeds on Dask (hil/tools/campaign.py)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("campaign", help="run a campaign of cases on Dask (local cluster, or --scheduler)")
    p.add_argument("file", help="campaign TOML (see campaigns/)")
    p.add_argument("--out", default=None, help="output directory (default out/campaign-<name>)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:8786", help="an existing Dask cluster")
    p.add_argument("--workers", type=int, default=None, help="local cluster: worker processes (default: cores)")
    p.add_argument(
        "--timeout", type=float, default=None, metavar="S", help="wall seconds per case (default: timeout_s, else 600)"
    )
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from hil.tools.campaign import load_campaign, run_campaign

    spec = load_campaign(args.file)
    out = Path(args.out or f"out/campaign-{spec['name']}")
    rows = run_campaign(args.file, out, args.scheduler, args.workers, args.timeout)
    failed = [r for r in rows if not r["passed"]]
    print(f"{len(rows)} cases, {len(rows) - len(failed)} passed; {out / 'cases.parquet'}, {out / 'summary.md'}")
    print((out / "summary.md").read_text(), file=sys.stderr)
    return 1 if failed else 0
