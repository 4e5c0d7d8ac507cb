"""`hil tune`: the linearised clutch actuator, outer-loop gains and stability margins."""

from __future__ import annotations

import argparse


def register(sub) -> None:
    tu = sub.add_parser("tune", help="linearise the clutch actuator, T-sigma outer-loop gains and stability margins")
    tu.add_argument("--capacity", type=float, default=150.0, help="operating point, target capacity in Nm")
    tu.add_argument("--params", default="detailed")
    tu.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from hil.tools.tune import print_tune, tune

    print_tune(tune(args.capacity, args.params))
    return 0
