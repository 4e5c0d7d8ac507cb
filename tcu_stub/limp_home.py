"""What the TCU does about a confirmed fault (tcu_stub/diagnosis.py finds them): limp home on one half (the failed
half vented, its gears refused), rails locked out, speed sensors substituted, the engine's torque limited; and
what TcuFault and TcuReaction say of it."""

from __future__ import annotations

import math
from typing import Final

from dbc.values import ShiftPhase, TcuReaction
from dbc.values import TcuFault as Fault

from .calibration import Calibration
from .diagnosis import Diagnosis, half_of
from .drive_state import DriveMode, DriveState
from .rails import RailControl
from .shift_sequence import ShiftSequence
from .shift_strategy import ShiftMap

SPEED_FAULTS: Final = (Fault.SPEED_SHAFT1, Fault.SPEED_SHAFT2, Fault.SPEED_OUTPUT)


class LimpHome:
    def __init__(
        self,
        cal: Calibration,
        state: DriveState,
        diag: Diagnosis,
        rails: RailControl,
        shift: ShiftSequence,
        shift_map: ShiftMap,
    ) -> None:
        self.state = state
        self.diag = diag
        self.rails = rails
        self.layout = rails.layout
        self.shift = shift
        self.map = shift_map
        self.rpm_per_kmh = 60.0 / (3.6 * 2.0 * math.pi * cal.vehicle.wheel_radius_m)
        self.reaction = TcuReaction.NONE

    def substitute(self, inp: dict[str, float]) -> dict[str, float]:
        """Speed sensors diagnosed as lost are replaced from the others: the output from the ESC's vehicle speed,
        a shaft in gear from the output speed times the gear's ratio."""
        confirmed = self.diag.confirmed
        if not confirmed or not any(f in confirmed for f in SPEED_FAULTS):
            return inp
        out = dict(inp)
        if Fault.SPEED_OUTPUT in confirmed:
            out["n_Output"] = inp.get("v_Vehicle", 0.0) * self.rpm_per_kmh
        for i, f in enumerate((Fault.SPEED_SHAFT1, Fault.SPEED_SHAFT2)):
            g = self.rails.engaged_gear(inp, i)
            if f in confirmed and g is not None:
                out[f"n_Shaft{i + 1}"] = self.map.engine_rpm(g, out.get("n_Output", 0.0))
        return out

    def react(self, t: float) -> bool:
        """After a diagnosis with confirmed faults: the gears left, limp home on the healthy half (the failed one
        vented), the reaction. True when the TCU must restart from the plant's state (the failed half carried)."""
        s, shift = self.state, self.shift
        failed = self.diag.failed_half()
        allowed = self._allowed(failed)
        restart = False
        if failed is not None and not s.vent[failed]:
            # limp home: vent the failed half (its clutch opens whatever its valve does), drive on the other
            s.vent[failed] = True
            s.t_vent = t
            s.preselect[failed] = None
            s.launch_gear = self.layout.lowest_forward(1 - failed)
            s.allowed = tuple(allowed)
            in_shift = s.mode is DriveMode.SHIFT
            if self.layout.shaft_of(s.gear) != failed:
                # driving (or launching) on the healthy half: go on; a shift into the failed half is called off
                if in_shift:
                    s.target = s.gear
                    shift.call_off()
                    s.mode = DriveMode.DRIVE
                s.t_vent = -math.inf  # nothing to wait for: this clutch already carries
            elif in_shift and shift.phase >= ShiftPhase.TORQUE and self.layout.shaft_of(s.target) != failed:
                # mid-shift out of the failed half: the healthy on-coming clutch already takes the torque, so
                # finish onto it with slip control rather than open it too
                s.gear = s.target
                shift.call_off()
                s.closed = [False, False]
                s.mode = DriveMode.RESUME
                s.t_vent = -math.inf
            else:
                restart = True
        s.allowed = tuple(allowed)
        forward = [g for g in allowed if g != "R"]
        if s.launch_gear not in allowed and forward:
            # its rail refused (a jam, a failed synchroniser): pull away, and slip at low speed, in the lowest gear
            # left, or the car coasting to a stop in 2nd drags the engine down until it stalls
            s.launch_gear = forward[0]
        self.reaction = self._reaction(failed)
        return restart

    def _allowed(self, failed: int | None) -> list[str]:
        """The forward gears left: none of a failed half, none of a rail that does not get there (but the one
        driving)."""
        layout = self.layout
        allowed = [g for g in layout.forward if failed is None or layout.shaft_of(g) != failed]
        for f in self.diag.confirmed:
            if Fault.RAIL1 <= f <= Fault.RAIL4:  # refuse the gears of a rail that does not get there
                rail = int(f) - int(Fault.RAIL1)
                allowed = [g for g in allowed if layout.rail_of[g][0] != rail or g == self.state.gear]
        return allowed

    def _reaction(self, failed: int | None) -> TcuReaction:
        if failed is not None:
            return TcuReaction.LIMP_EVEN if failed == 0 else TcuReaction.LIMP_ODD
        confirmed = self.diag.confirmed
        if Fault.SUPPLY_LOW in confirmed:
            return TcuReaction.TORQUE_LIMIT
        if any(Fault.RAIL1 <= f <= Fault.RAIL4 for f in confirmed):
            return TcuReaction.GEAR_LOCKOUT
        if any(f in confirmed for f in SPEED_FAULTS):
            return TcuReaction.SUBSTITUTE
        return TcuReaction.NONE

    def fault_code(self, bus_fault: Fault, thermal: Fault) -> Fault:
        """What TcuFault says: a lost bus first, then the diagnosis (the fault reacted to), then the thermal state."""
        if bus_fault is not Fault.NONE:
            return bus_fault
        failed = self.diag.failed_half()
        for f in self.diag.confirmed:
            if failed is None or half_of(f) == failed:
                return Fault(f)
        return thermal
