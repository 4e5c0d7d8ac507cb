"""Arguments shared by several subcommands."""

from __future__ import annotations

import argparse
from pathlib import Path

SET_HELP = (
    "change one plant parameter, e.g. clutch.touch_point_m=0.0015 (repeatable; TOML value syntax; checked like "
    "the parameter file)"
)
SCENARIO_DIR = Path(__file__).resolve().parents[2] / "plant" / "scenarios"


def list_scenarios() -> list[str]:
    """The scenario names, without importing plant.scenario (numpy: seconds of start-up in the emulated VM,
    which `hil tcu` does not need)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def add_set_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help=SET_HELP)


def add_fault_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND:TARGET@T[-T2][=VALUE]",
        help="inject a plant fault (repeatable), e.g. valve_stuck:1@5=0.5 or pump_weak:0@2-10=0.2; "
        "`hil faults --list` shows the kinds, targets and values",
    )
    p.add_argument(
        "--bus-fault",
        action="append",
        default=[],
        metavar="MESSAGE:ACTION@T1-T2[=VALUE]",
        help="change a message's frames between the nodes for a window (repeatable): drop, delay (=ms), repeat, "
        "corrupt_crc, corrupt_counter, wrong_dlc, freeze (=SIGNAL); e.g. TCU_ClutchCmd:drop@5-5.5",
    )
