"""Pulling away (LAUNCH, with hill-start assist) and re-engaging a gear at speed (RESUME): a clutch slipped to its
shaft under speed control, locked once the slip is gone."""

from __future__ import annotations

from dbc.values import TcuFault as Fault

from .calibration import Calibration
from .clutch_control import ClutchController, Phase
from .drive_state import DriveMode, DriveState
from .rails import RailControl
from .reading import S_C, Reading


class Launch:
    def __init__(
        self,
        cal: Calibration,
        state: DriveState,
        clutches: tuple[ClutchController, ClutchController],
        rails: RailControl,
    ) -> None:
        lc = cal.launch
        self.state = state
        self.clutches = clutches
        self.rails = rails
        self.creep_torque_nm = lc.creep_torque_nm
        self.target_rpm_base = lc.target_rpm_base
        self.target_rpm_slope = lc.target_rpm_slope
        self.speed_gain_nm_per_rpm = lc.speed_gain_nm_per_rpm
        self.lock_rpm = lc.lock_rpm
        self.lock_min_rpm = lc.lock_min_rpm
        self.rollback_kmh = lc.rollback_kmh
        self.hold_release_nm = lc.hold_release_nm
        self.pedal_on = cal.driver.pedal_on
        self.vent_settle_s = cal.diagnosis.vent_settle_s

    def launch(self, t: float, inp: dict[str, float], r: Reading, thermal: Fault) -> list[float]:
        """Slip the launch gear's clutch (K1 in 1st; K2 in 2nd in limp home on the even half), holding the engine at
        a pedal-dependent speed, until the shaft catches it."""
        s = self.state
        targets = [0.0, 0.0]
        g = s.launch_gear
        a = self.rails.layout.shaft_of(g)
        s.gear = s.target = g
        if not self.rails.engaged(inp, g) or t - s.t_vent < self.vent_settle_s:
            s.preselect[a] = g
            return targets
        s.mode = DriveMode.LAUNCH
        c = self.clutches[a]
        if c.phase is Phase.OPEN or c.phase is Phase.EMPTYING:
            c.request_prefill(t)
        if thermal is Fault.CLUTCH_OVERHEAT:
            # protection: the clutch opens and stays open until the estimate has cooled, as production DCTs do
            # with an overheated clutch; the ESC holds the car meanwhile (HoldReq), so it does not roll back
            c.request_open(t)
            s.hold = True
            return targets
        n_target = self.target_rpm_base + self.target_rpm_slope * r.pedal
        if thermal is Fault.CLUTCH_HOT:  # warning: pull away at the base engine speed (less slip power)
            n_target = self.target_rpm_base
        # hill-start assist: a launch that rolls back (a steep grade, a hot and fading clutch) asks the ESC to hold
        # the car until the clutch (by its own capacity estimate) can hold it, then lets it go; if it rolls back
        # again, it holds again. A flickering request (only while rolling faster than the threshold) let the car
        # roll back over a metre in small steps
        if r.v_kmh < -self.rollback_kmh:
            s.hill_hold = True
        elif s.hill_hold and c.capacity_at(inp.get(S_C[a], 0.0)) >= self.hold_release_nm:
            s.hill_hold = False
        s.hold = s.hill_hold
        if r.pedal < self.pedal_on:
            targets[a] = self.creep_torque_nm
        else:
            targets[a] = max(0.0, r.t_demand_nm + self.speed_gain_nm_per_rpm * (r.n_engine_rpm - n_target))
        slip = r.n_engine_rpm - r.n_shaft_rpm[a]
        if abs(slip) < self.lock_rpm and r.n_engine_rpm > self.lock_min_rpm and c.ready:
            self.lock(a, targets, r.t_engine_nm)
        return targets

    def resume(self, t: float, inp: dict[str, float], r: Reading) -> list[float]:
        """Re-engage the gear at speed: engage it on its shaft, then close its clutch with slip control, which
        pulls the engine to the shaft speed from above or below, and lock when the slip is gone."""
        s = self.state
        targets = [0.0, 0.0]
        g = s.gear
        a = self.rails.layout.shaft_of(g)
        if not self.rails.engaged(inp, g) or t - s.t_vent < self.vent_settle_s:
            # the clutch is open (the gear not in yet, or the failed half still draining: closing this one now
            # would tie the gearbox up): the engine must not flare to the rev limit meanwhile
            s.intervention = (True, 0.0)
            return targets
        c = self.clutches[a]
        if c.phase is Phase.OPEN or c.phase is Phase.EMPTYING:
            c.request_prefill(t)
        slip = r.n_engine_rpm - r.n_shaft_rpm[a]
        targets[a] = max(r.t_demand_nm, 0.0) + self.speed_gain_nm_per_rpm * abs(slip)
        if abs(slip) < self.lock_rpm and c.ready:
            self.lock(a, targets, r.t_engine_nm)
        return targets

    def lock(self, shaft: int, targets: list[float], t_in: float) -> None:
        """The slipping clutch on `shaft` has caught the shaft speed: closed, driving on."""
        s = self.state
        s.mode = DriveMode.DRIVE
        s.hill_hold = False
        s.closed[shaft] = True
        s.t_gear = 0.0
        targets[shaft] = s.closed_target(t_in)
