"""The TCU stub's drive mode and the state its parts share (tcu.py, launch.py, shift_sequence.py, limp_home.py).

DriveMode is the one answer to "what is the TCU doing": the mode a step starts in decides which part runs it.

    SAFE ------(plant seen, inputs fresh: restart)-----> STANDSTILL | RESUME
    STANDSTILL --(launch gear engaged)--> LAUNCH --(slip caught)--> DRIVE
    DRIVE --(shift map)--> SHIFT --(FINISH held)--> DRIVE
    DRIVE --(limp home, same shaft)--> RESUME --(slip caught)--> DRIVE
    any --(stop on the brake)--> STANDSTILL;  any --(critical input lost)--> SAFE

Limp home is not a mode: it is a degradation (a vented half, refused gears) under which the modes above run
on the healthy half, as a limp-home car still stops, pulls away, drives and shifts (limp_home.py).
"""

from __future__ import annotations

import math
from enum import IntEnum
from typing import Final

from dbc.values import ShiftPhase

from .calibration import Calibration
from .rails import GearLayout

NO_TORQUE_LIMIT_NM: Final = 1000.0  # TrqLimitReq at the top of its DBC range: no limit


class DriveMode(IntEnum):
    SAFE = 0  # no plant yet, or a critical input lost: both clutches drained, the engine asked to hold its speed
    STANDSTILL = 1  # stopped, or waiting for the launch gear: clutches open, the lowest gears preselected
    LAUNCH = 2  # slipping the launch clutch, the engine held at a pedal-dependent speed, until the shaft catches it
    DRIVE = 3  # in gear, its clutch closed; the shift map decides the next gear
    SHIFT = 4  # a shift in progress (ShiftSequence.phase says where)
    RESUME = 5  # re-engaging a gear at speed with slip control (after a fault, or limp home's same-shaft shift)


class DriveState:
    """What the drive modes share: the mode, the gears, the clutches' closed flags, the requests to the engine and
    ESC, and the limp-home restrictions. A plain class (compiled: C fields)."""

    def __init__(self, cal: Calibration, layout: GearLayout) -> None:
        self.mode = DriveMode.SAFE
        self.gear = "1"  # gear whose clutch carries (or will carry) the torque
        self.target = "1"
        self.preselect: list[str | None] = ["1", "2"]  # gear wanted on each shaft
        self.closed = [False, False]  # per shaft: its clutch closed (locked) on the gear
        self.t_gear = 0.0  # time in the current gear (the shift map's minimum)
        self.t_preselect = -math.inf  # when the idle shaft's preselection last changed
        self.releasing: str | None = None  # a gear whose clutch a stop is opening (GearCurrent says it until empty)
        self.hold = False  # HoldReq: the ESC holds the car
        self.hill_hold = False  # a launch that rolled back: held until the clutch can hold the car (latched)
        self.intervention = (False, NO_TORQUE_LIMIT_NM)  # (TrqIntervReq, TrqLimitReq)
        # limp home (limp_home.py): vented halves, the gears left, the gear to pull away in
        self.vent = [False, False]
        self.t_vent = -math.inf  # when a half was vented: the other clutch closes only once it has drained
        self.allowed: tuple[str, ...] = layout.forward
        self.launch_gear = layout.lowest_forward(0)
        self.closed_margin = cal.shift.closed_margin
        self.closed_offset_nm = cal.shift.closed_offset_nm

    def closed_target(self, t_in: float) -> float:
        """What a closed clutch is asked to carry for an engine torque `t_in`: with margin, never less than offset."""
        return self.closed_margin * max(t_in, 0.0) + self.closed_offset_nm

    def bus_phase(self, shift_phase: ShiftPhase) -> ShiftPhase:
        """TCU_Status.ShiftPhase: the shift's phase in a shift, LAUNCH while slipping a clutch to a shaft."""
        mode = self.mode
        if mode is DriveMode.SHIFT:
            return shift_phase
        if mode is DriveMode.LAUNCH or mode is DriveMode.RESUME:
            return ShiftPhase.LAUNCH
        return ShiftPhase.NONE
