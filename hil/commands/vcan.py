"""`hil vcan up | down | exec`: a vcan0 here, or a throwaway VM with one where the kernel has no CAN."""

from __future__ import annotations

import argparse


def register(sub) -> None:
    v = sub.add_parser("vcan", help="create/remove vcan0, or run a command where a vcan0 exists (a VM if needed)")
    vsub = v.add_subparsers(dest="action", required=True)
    for action in ("up", "down"):
        va = vsub.add_parser(action, help=f"{action} vcan0 (needs root and kernel CAN)")
        va.add_argument("--channel", default="vcan0")
        va.set_defaults(func=main)
    ve = vsub.add_parser("exec", help="run CMD with a vcan0: here if the kernel has CAN, else in a virtme-ng VM")
    ve.add_argument("--rwdir", default=".", help="directory the VM may write (default .)")
    ve.add_argument("cmd", nargs=argparse.REMAINDER, help="the command, after --")
    ve.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from hil.can.vcan import vcan_down, vcan_exec, vcan_up

    if args.action == "up":
        return vcan_up(args.channel)
    if args.action == "down":
        return vcan_down(args.channel)
    return vcan_exec(args.cmd, args.rwdir)
