"""A shift: PRESELECT -> PREFILL -> TORQUE <-> INERTIA -> FINISH (ShiftPhase, used only here and on the bus).

Up-shifts and power-on down-shifts hand the torque over first (TORQUE), then synchronise the engine (INERTIA); a
coast down-shift opens the off-going clutch and synchronises first. In the code, `a` is the off-going shaft and
`b` the on-coming one.
"""

from __future__ import annotations

from dbc.values import ShiftPhase

from .adaptation import RAD_S_PER_RPM, InertiaPhaseFriction, Learnt
from .calibration import Calibration
from .clutch_control import ClutchController, Phase
from .drive_state import DriveMode, DriveState
from .rails import RailControl
from .reading import S_C, Reading


class MovingAverage:
    """The mean of the last n samples (a running sum over a ring buffer)."""

    def __init__(self, n: int) -> None:
        self.buf = [0.0] * n
        self.n = n
        self.i = 0
        self.count = 0
        self.total = 0.0

    def add(self, x: float) -> float:
        self.total += x - self.buf[self.i]
        self.buf[self.i] = x
        self.i = (self.i + 1) % self.n
        if self.count < self.n:
            self.count += 1
        return self.total / self.count


class ShiftSequence:
    def __init__(
        self,
        cal: Calibration,
        h: float,
        state: DriveState,
        clutches: tuple[ClutchController, ClutchController],
        rails: RailControl,
        learnt: tuple[Learnt, Learnt],
    ) -> None:
        sh = cal.shift
        self.h = h
        self.state = state
        self.clutches = clutches
        self.rails = rails
        self.layout = rails.layout
        self.learnt = learnt
        self.adapt_on = cal.adaptation.enabled
        self.inertia_friction = InertiaPhaseFriction(cal.adaptation, cal.engine.inertia_kg_m2)
        self.j_engine = cal.engine.inertia_kg_m2
        self.phase = ShiftPhase.NONE
        self.t_phase = 0.0
        self.t_before = 0.0  # engine torque when the shift began
        self.off_shaft = 0
        self.shift_up = True
        self.slip0: float | None = None
        self.slip_integral = 0.0  # rpm s over the inertia phase
        self.caught = False  # the crank has reached the on-coming shaft in this inertia phase
        # crank against each shaft, rpm, averaged over one period of the dual-mass flywheel's ringing (a moving
        # average has a zero there; a first-order low-pass left +-20 rpm of it and claimed FINISH with slip)
        n_avg = max(1, round(sh.sync_window_s / h))
        self.slip_avg = (MovingAverage(n_avg), MovingAverage(n_avg))
        self.sync_time = [0.0, 0.0]  # how long each has been within sync_rpm
        self.s_on = (0.0, 0.0)  # plate positions received this step
        self.torque_phase_s = sh.torque_phase_s
        self.handover_lead = sh.handover_lead
        self.handover_fraction = sh.handover_fraction
        self.handover_wait_s = sh.handover_wait_s
        self.inertia_target_s = sh.inertia_target_s
        self.sync_rpm = sh.sync_rpm
        self.sync_hold_s = sh.sync_hold_s
        self.intervention_fraction = sh.intervention_fraction
        self.landing_fraction = sh.landing_fraction
        self.landing_reserve = sh.landing_reserve
        self.inertia_integral = sh.inertia_integral_nm_per_rpm_s
        self.power_on_above_nm = sh.power_on_above_nm
        self.min_reference_torque_nm = sh.min_reference_torque_nm
        self.flare_hold_fraction = sh.flare_hold_fraction
        self.finish_hold_s = sh.finish_hold_s

    def observe(self, r: Reading, s_c: tuple[float, float]) -> None:
        """Every step: the crank's slip against each shaft, averaged, and how long it has been in the sync band."""
        self.s_on = s_c
        h = self.h
        for i in (0, 1):
            near = abs(self.slip_avg[i].add(r.n_engine_rpm - r.n_shaft_rpm[i])) < self.sync_rpm
            self.sync_time[i] = self.sync_time[i] + h if near else 0.0

    def begin(self, t: float, want: str, t_in: float) -> None:
        s = self.state
        s.target = want
        s.preselect[self.layout.shaft_of(want)] = want
        self.t_before = max(t_in, 0.0)
        self.off_shaft = self.layout.shaft_of(s.gear)
        self.slip0 = None
        forward = self.layout.forward
        self.shift_up = forward.index(want) > forward.index(s.gear)
        s.mode = DriveMode.SHIFT
        self._enter(ShiftPhase.PRESELECT, t)

    def call_off(self) -> None:
        """The shift is abandoned (both clutches open, or limp home): no phase left."""
        self.phase = ShiftPhase.NONE

    def _enter(self, phase: ShiftPhase, t: float) -> None:
        self.phase, self.t_phase = phase, t

    def step(self, t: float, inp: dict[str, float], r: Reading) -> list[float]:
        """One step of the shift: the clutch torque targets (off-going and on-coming by shaft)."""
        a, b = self.off_shaft, self.layout.shaft_of(self.state.target)
        targets = [0.0, 0.0]
        t_hold = self.state.closed_target(self.t_before)
        if self.phase is ShiftPhase.PRESELECT:
            targets[a] = t_hold
            if self.rails.engaged(inp, self.state.target):
                self.clutches[b].request_prefill(t)
                self._enter(ShiftPhase.PREFILL, t)
        if self.phase is ShiftPhase.PREFILL:
            targets[a] = t_hold
            self._after_prefill(t, a, b)
        if self.phase is ShiftPhase.TORQUE:
            self._torque_phase(t, inp, r, a, b, t_hold, targets)
        if self.phase is ShiftPhase.INERTIA:
            self._inertia_phase(t, r, a, b, targets)
        if self.phase is ShiftPhase.FINISH:
            targets[b] = self.state.closed_target(max(r.t_engine_nm, self.t_before))
            # hold FINISH for at least two status cycles so every trace shows it
            if self.clutches[a].phase is Phase.OPEN and t - self.t_phase >= self.finish_hold_s:
                self.state.preselect[a] = None
                self.phase = ShiftPhase.NONE
                self.state.mode = DriveMode.DRIVE
        return targets

    def synchronised(self, shaft: int) -> bool:
        """The on-coming clutch has caught its shaft: the crank's speed (it rings on the dual-mass flywheel
        after a lock-up) low-passed, within sync_rpm of the shaft for sync_hold_s."""
        return self.sync_time[shaft] >= self.sync_hold_s

    def _power_on(self) -> bool:
        return self.t_before > self.power_on_above_nm

    def _reference_torque(self) -> float:
        return max(self.t_before, self.min_reference_torque_nm)

    def _sync_boost(self, slip_rpm: float) -> float:
        """Clutch torque beyond the engine's that brings `slip_rpm` to zero in inertia_target_s."""
        return self.j_engine * abs(slip_rpm) * RAD_S_PER_RPM / self.inertia_target_s

    def _after_prefill(self, t: float, a: int, b: int) -> None:
        """The on-coming clutch is at its touch point: up-shifts and power-on down-shifts hand over torque first;
        a coast down-shift opens the off-going clutch and synchronises first."""
        if not self.clutches[b].ready:
            return
        up, power_on = self.shift_up, self._power_on()
        self._enter(ShiftPhase.TORQUE if up or not power_on else ShiftPhase.INERTIA, t)
        if not up and not power_on:
            self.clutches[a].request_open(t)

    def _torque_phase(
        self, t: float, inp: dict[str, float], r: Reading, a: int, b: int, t_hold: float, targets: list[float]
    ) -> None:
        alpha = min(1.0, (t - self.t_phase) / self.torque_phase_s)
        t_ref = self._reference_torque()
        on = self.clutches[b]
        if self.shift_up:
            targets[b] = alpha * t_ref * self.handover_lead
            targets[a] = (1.0 - alpha) * t_hold
            # hand over when the on-coming clutch carries the torque (capacity from its position), not by time
            carried = on.capacity_at(inp.get(S_C[b], 0.0))
            late = t - self.t_phase > self.torque_phase_s + self.handover_wait_s
            if alpha >= 1.0 and (carried >= self.handover_fraction * t_ref or late):
                self.clutches[a].request_open(t)
                self._enter(ShiftPhase.INERTIA, t)
            return
        if self._power_on():
            # a power-on down-shift (synchronised by the flare before this phase) hands over the torque the engine
            # gives now: a driver who pressed on during the flare (WLTC 5->4: 19 Nm at the request, 68 Nm at the
            # hand-over) made a ramp to the request's torque re-slip the clutch. A coast down-shift still has to pull
            # the engine up: clamping it to a rising torque yanked it and rang the crank for longer than a claim may lag
            t_ref = max(t_ref, r.t_engine_nm)
            t_hold = max(t_hold, self.state.closed_target(r.t_engine_nm))
        targets[b] = alpha * t_hold + (1 - alpha) * t_ref
        targets[a] = (1.0 - alpha) * t_ref
        if alpha >= 1.0:
            self.clutches[a].request_open(t)
            slip = r.n_engine_rpm - r.n_shaft_rpm[b]
            if self.synchronised(b):
                self._finish(t)
            else:  # handed over but not synchronised (a coast down-shift): pull the engine to the shaft
                targets[b] = max(targets[b], abs(r.t_engine_nm) + self._sync_boost(slip))
                self._clamp_near_sync(b, r, targets)

    def _inertia_phase(self, t: float, r: Reading, a: int, b: int, targets: list[float]) -> None:
        slip = r.n_engine_rpm - r.n_shaft_rpm[b]
        boost = self._sync_boost(slip)
        # at least what the engine itself pulls or drags: in a coast up-shift (engine torque below zero) a clutch
        # asked for less lets the engine fall below the shaft as the boost fades, and it crosses the sync band
        t_ref = max(self._reference_torque(), abs(r.t_engine_nm))
        if self.shift_up:
            self._upshift_inertia(r, b, slip, boost, t_ref, targets)
            if self.synchronised(b):  # both signs: an engine dragged below the shaft is not synchronised
                self._finish(t)
        elif self._power_on():
            targets[a] = self.flare_hold_fraction * t_ref  # let the engine flare up to the lower gear's speed
            targets[b] = 0.0
            if slip > -self.sync_rpm:
                self._enter(ShiftPhase.TORQUE, t)
        else:
            targets[b] = abs(r.t_engine_nm) + boost
            self._clamp_near_sync(b, r, targets)
            if self.synchronised(b):
                self._finish(t)

    def _upshift_inertia(
        self, r: Reading, b: int, slip: float, boost: float, t_ref: float, targets: list[float]
    ) -> None:
        """The up-shift's inertia phase: the on-coming clutch pulls the engine down, the engine's torque reduced."""
        if self.slip0 is None:
            self.slip0 = max(slip, 1.0)
            self.slip_integral = 0.0
            self.inertia_friction.reset()
            self.caught = False
        # the impulse balance holds only while the clutch slips: from the first time the crank reaches the
        # shaft the clutch may be locked (capacity above what it carries) while the sync check still averages
        self.caught = self.caught or slip <= self.sync_rpm
        if self.adapt_on and self.learnt[b].kiss_updates >= 2 and not self.caught:
            s_on = self.s_on[b]
            self.inertia_friction.sample(
                self.h, r.t_engine_nm, r.n_engine_rpm * RAD_S_PER_RPM, self.clutches[b].characteristic_at(s_on)
            )
        # closed loop on what the slip does: a clutch that carries less than believed (friction not yet
        # learnt, a glazed lining) is asked for more the longer the slip stays
        self.slip_integral += abs(slip) * self.h
        # soft landing: give the engine its torque back as the slip closes, so that locking up
        # does not cut the engine's inertia torque from the output at once; the clutch takes a reserve
        # for its own capacity error meanwhile, or the returning torque makes it slip again after sync
        land = min(max(1.0 - slip / (self.landing_fraction * self.slip0), 0.0), 1.0)
        reserve = land * self.landing_reserve * t_ref
        targets[b] = t_ref + boost + reserve + self.inertia_integral * self.slip_integral
        frac = self.intervention_fraction
        self.state.intervention = (True, (frac + (1.0 - frac) * land) * t_ref)
        self._clamp_near_sync(b, r, targets)

    def _clamp_near_sync(self, b: int, r: Reading, targets: list[float]) -> None:
        """Once the slip is in the sync band, the on-coming clutch is clamped as FINISH would clamp it: asked for
        only the engine's torque plus a fading boost, it let the engine slip again (a torque rise, the flywheel's
        ringing) between the plant's synchronisation and the claim."""
        if self.sync_time[b] > 0.0:
            targets[b] = max(targets[b], self.state.closed_target(max(r.t_engine_nm, self.t_before)))

    def _finish(self, t: float) -> None:
        s = self.state
        b = self.layout.shaft_of(s.target)
        if self.phase is ShiftPhase.INERTIA and self.shift_up and self.adapt_on:
            learnt = self.learnt[b]
            self.inertia_friction.finish(learnt)
            self.clutches[b].set_learnt(learnt.touch_offset_m, learnt.friction_factor)
        s.closed = [False, False]
        s.closed[b] = True
        s.gear = s.target
        s.t_gear = 0.0
        self._enter(ShiftPhase.FINISH, t)
