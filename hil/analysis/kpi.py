"""Shift KPIs, bus statistics and E2E results from a decoded trace.

`hil run` writes its report with these same functions on the trace it wrote,
so `hil analyze` on that trace gives the same numbers by construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dbc.values import E_SLIP_WRAP, SIGNAL_ENUMS, ClutchPhase, Gear, ShiftPhase, TcuFault
from hil.analysis.filters import butter2_lowpass, filtfilt2
from hil.analysis.safety import crc_ok, stall_times
from hil.analysis.safety import failures as safety_failures
from hil.can.busload import frame_bits
from hil.can.contract import Contract
from hil.can.e2e import COUNTER_MODULO, DEFAULT_MAX_DELTA, E2EStatus
from hil.traces.reader import Frames, Trace, decode_frames

SHIFT_NONE, PRESELECT, PREFILL, TORQUE, INERTIA, FINISH, LAUNCH = (int(p) for p in ShiftPhase)
#: gear code -> the name reports use ("N", "1".."7", "R")
GEAR_NAMES = {int(g): g.name.removeprefix("G") for g in Gear if g is not Gear.INVALID}
MIN_DRIVE_TORQUE_NM = 50.0  # output torque before a shift below which min_output_torque_ratio is not defined


def _interp(t: np.ndarray, ts: np.ndarray, vs: np.ndarray) -> np.ndarray:
    return np.interp(t, ts, vs) if len(ts) else np.zeros_like(t)


def _phase_time(t: np.ndarray, ph: np.ndarray, lo: float, hi: float, phase: int) -> float:
    """Time spent in `phase` within [lo, hi), from a sampled phase signal."""
    sel = (t >= lo) & (t < hi)
    if sel.sum() < 2:
        return 0.0
    ts, ps = t[sel], ph[sel]
    dt = np.diff(ts, append=hi)
    return float(np.sum(dt[ps == phase]))


@dataclass(frozen=True)
class ShiftJudge:
    """How a shift is judged from the plant's side (its HIL_Truth frames and its speed and torque outputs)."""

    sync_band_rpm: float = 20.0  # engine and on-coming shaft synchronised within this (either sign of slip) ...
    sync_hold_s: float = 0.05  # ... for this long, with the new gear engaged and the off-going clutch open
    open_nm: float = 5.0  # a clutch with at most this capacity is open
    touch_nm: float = 2.0  # capacity above this: the on-coming clutch has reached its touch point
    handover_nm: float = 5.0  # off-going clutch transmitting at most this: the torque is handed over
    steady_s: float = 0.2  # output torque averaged over this before the request and after completion
    jerk_lowpass_hz: float = 5.0  # comfort jerk: a_Vehicle through a 2nd-order Butterworth, zero phase
    min_drive_nm: float = MIN_DRIVE_TORQUE_NM  # below this output torque the torque ratio is not defined
    # the controller's status may lag the plant's completion by this much (its 10 ms frame, and a crank speed that
    # rings on the dual-mass flywheel for a few periods after a lock-up) before a stale gear is a finding
    claim_grace_s: float = 0.1
    # a shift still running when the trace ends less than this after its request is `unfinished at end`, not failed
    unfinished_s: float = 1.5
    # a shift the controller calls off (its ShiftPhase leaves the shift, or a new target, without FINISH) must leave
    # the plant within this time driving the old gear, the next request's gear, or in neutral (both clutches open)
    cancel_settle_s: float = 1.0
    kickdown_pct: float = 90.0  # accelerator at a new, lower target: a kick-down
    brake_on_pct: float = 5.0


JUDGE = ShiftJudge()
#: gear code -> the shaft (and clutch) it is on, from the DBC's value tables of HIL_Truth.GearEngaged1/2 (the judge's
#: one gearbox layout: the plant's is in its parameters, the TCU's in its calibration)
GEAR_SHAFT = {g: shaft for shaft in (1, 2) for g in SIGNAL_ENUMS[f"GearEngaged{shaft}"][1] if g != Gear.N}


def _first_run(ok: np.ndarray, start: int, n: int) -> int | None:
    """First index i >= start where ok[i : i + n] are all true."""
    run = 0
    for i in range(start, len(ok)):
        run = run + 1 if ok[i] else 0
        if run >= n:
            return i - n + 1
    return None


def _rows(msg, name: str, i0: int, i1: int) -> np.ndarray:
    """msg[name][i0:i1], decoding only those rows where the trace decodes lazily (hil.traces.reader)."""
    return msg.rows(name, i0, i1) if hasattr(msg, "rows") else msg[name][i0:i1]


def _first(mask: np.ndarray, start: int) -> int | None:
    idx = np.flatnonzero(mask[start:])
    return int(start + idx[0]) if len(idx) else None


class PlantView:
    """The plant's state on the HIL_Truth time base: engaged gears, capacities, slip (engine vs shafts)."""

    def __init__(self, dec: dict, judge: ShiftJudge = JUDGE) -> None:
        truth, eng, spd = dec["HIL_Truth"], dec.get("ECM_Engine"), dec.get("MECH_Speeds")
        self.judge = judge
        self.t = truth["t"]
        self.truth = truth
        self.gear = {k: truth[f"GearEngaged{k}"].astype(int) for k in (1, 2)}
        self.cap = {k: truth[f"T_C{k}_Cap"] for k in (1, 2)}
        slip3 = dec.get("HIL_Truth3")
        if slip3 is not None and len(slip3["t"]):  # the clutches' own slip (the crank rings on its flywheel)
            self.slip = {k: _interp(self.t, slip3["t"], slip3[f"Slip_K{k}"]) for k in (1, 2)}
        else:  # a trace of a plant without it: crank speed against the shafts
            n_e = _interp(self.t, eng["t"], eng["n_Engine"]) if eng is not None else np.zeros_like(self.t)
            self.slip = {
                k: n_e - (_interp(self.t, spd["t"], spd[f"n_Shaft{k}"]) if spd is not None else 0.0) for k in (1, 2)
            }

    def driving_gear(self) -> np.ndarray:
        """Per sample, the gear through which the engine drives (engaged, clutch closed and synchronised), else 0."""
        j = self.judge
        out = np.zeros(len(self.t), dtype=int)
        for k in (1, 2):
            carry = (self.gear[k] > 0) & (self.cap[k] > j.open_nm) & (np.abs(self.slip[k]) <= j.sync_band_rpm)
            stronger = self.cap[k] >= self.cap[3 - k]
            out = np.where(carry & ((out == 0) | stronger), self.gear[k], out)
        return out


def driving_gear_now(out, judge: ShiftJudge = JUDGE) -> int:
    """The gear the engine drives through, from one set of plant outputs (as PlantView.driving_gear)."""
    best, best_cap = 0, -1.0
    for gear_key, cap_key, slip_key, shaft_key in _NOW_KEYS:  # (called every step of a run: no key is formatted)
        gear, cap = int(out.get(gear_key, 0)), float(out.get(cap_key, 0.0))
        slip = out.get(slip_key)
        if slip is None:
            slip = float(out.get("n_Engine", 0.0)) - float(out.get(shaft_key, 0.0))
        if gear and cap > judge.open_nm and abs(float(slip)) <= judge.sync_band_rpm and cap >= best_cap:
            best, best_cap = gear, cap
    return best


_NOW_KEYS = tuple((f"GearEngaged{k}", f"T_C{k}_Cap", f"Slip_K{k}", f"n_Shaft{k}") for k in (1, 2))


def _lowpass(x: np.ndarray, t: np.ndarray, f_hz: float) -> np.ndarray:
    if len(x) < 16:
        return x
    fs = 1.0 / float(np.median(np.diff(t)))
    b, a = butter2_lowpass(min(f_hz / (fs / 2.0), 0.99))
    return filtfilt2(b, a, x)


def shifts(dec: dict, judge: ShiftJudge = JUDGE) -> list[dict]:
    """One row per shift the controller requested (TCU_Status), judged from the plant's side.

    A shift starts at the request and is complete when the plant shows the new gear engaged, the off-going
    clutch open and the engine synchronised with the on-coming shaft (ShiftJudge) ; a shift that never gets
    there is a row with completed False and the reason. Pre-fill ends when the on-coming clutch reaches its
    touch point, the torque phase when the off-going clutch transmits no more torque, the inertia phase at
    completion. The controller's own claims (its FINISH phase, its current gear) are compared: a claim the
    plant does not confirm is listed under `findings`.
    """
    st, truth, truth2 = dec.get("TCU_Status"), dec.get("HIL_Truth"), dec.get("HIL_Truth2")
    if st is None or truth is None or len(st["t"]) < 2 or len(truth["t"]) < 4:
        return []
    j = judge
    view = PlantView(dec, judge)
    tt = view.t
    dt = float(np.median(np.diff(tt)))
    hold_n = max(1, int(math.ceil(j.sync_hold_s / dt - 1e-9)))
    drive = view.driving_gear()
    a_f = _lowpass(truth["a_Vehicle"], tt, j.jerk_lowpass_hz)
    jerk = np.gradient(a_f, tt)
    cmd = dec.get("TCU_ClutchCmd")
    eng = dec.get("ECM_Engine")
    t, ph, tgt = st["t"], st["ShiftPhase"].astype(int), st["GearTarget"].astype(int)
    active = (ph >= PRESELECT) & (ph <= FINISH)
    # a shift starts where the controller enters one, or changes its target within one (a new target calls it off)
    starts = np.flatnonzero(active & ~(np.r_[False, active[:-1]] & (tgt == np.r_[-1, tgt[:-1]])))
    out = []
    tail_s = max(j.steady_s, 0.1)  # what the KPIs read after the completion (or the end of the search)
    for n, i0 in enumerate(starts):
        t_req = float(t[i0])
        t_next = float(t[starts[n + 1]]) if n + 1 < len(starts) else float("inf")
        to = int(st["GearTarget"][i0])
        on = GEAR_SHAFT.get(to, 1)
        off = 3 - on
        k0 = int(np.searchsorted(tt, t_req))
        k_end = int(np.searchsorted(tt, t_next))  # the search ends at the next request
        frm = int(drive[k0 - 1]) if k0 > 0 else 0
        # the shift's window of the truth samples: from the steady torque before the request to what is read
        # after the end of its search; every mask below is over this window only (w0: its first sample)
        w0 = int(np.searchsorted(tt, t_req - j.steady_s))
        w1 = int(np.searchsorted(tt, float(tt[min(k_end, len(tt)) - 1]) + tail_s, side="right")) + 1
        ts = tt[w0:w1]
        engaged = view.gear[on][w0:w1] == to
        opened = view.cap[off][w0:w1] <= j.open_nm
        synced = np.abs(view.slip[on][w0:w1]) <= j.sync_band_rpm
        ok = engaged & opened & synced
        ok[k_end - w0 :] = False
        kc = _first_run(ok, k0 - w0, hold_n)
        entry: dict = {
            "from_gear": GEAR_NAMES.get(frm, str(frm)),
            "to_gear": GEAR_NAMES.get(to, str(to)),
            "t_request_s": round(t_req, 4),
            "completed": kc is not None,
        }
        k_stop = kc if kc is not None else min(k_end, len(tt)) - 1 - w0
        touch = view.cap[on][w0:w1] > j.touch_nm
        touch[k_stop + 1 :] = False
        kt = _first(touch, k0 - w0)
        t_fill = t_req
        if cmd is not None and len(cmd["t"]) and kt is not None:
            c0 = int(np.searchsorted(cmd["t"], t_req))
            c1 = int(np.searchsorted(cmd["t"], ts[kt], side="right"))  # a fill that starts after the touch: none
            kf = _first(_rows(cmd, f"S_CCV{on}", c0, c1) > 0.0, 0)
            if kf is not None:
                t_fill = float(cmd["t"][c0 + kf])
        t_touch = float(ts[kt]) if kt is not None else None
        entry["prefill_s"] = round(t_touch - t_fill, 4) if t_touch is not None else None
        t_hand = None
        if kt is not None and truth2 is not None and len(truth2["t"]):
            tk_off = np.abs(_interp(ts, truth2["t"], truth2[f"T_K{off}"]))
            handed = tk_off <= j.handover_nm
            handed[k_stop + 1 :] = False
            kh = _first(handed, kt)
            t_hand = float(ts[kh]) if kh is not None else None
        outcome = {"outcome": "completed"} if kc is not None else _outcome(dec, st, i0, t_next, to, j, view, drive)
        entry["outcome"] = outcome.pop("outcome")
        entry.update(outcome)
        if kc is None:
            k_a = k0 - w0
            reason = [
                name
                for name, cond in (
                    (f"gear {GEAR_NAMES.get(to)} never engaged", engaged),
                    (f"clutch {off} never opened", opened),
                    ("the on-coming clutch never reached its touch point", touch),
                    ("the engine never synchronised with the on-coming shaft", synced),
                )
                if not cond[k_a : k_stop + 1].any()
            ]
            entry["failure"] = "; ".join(reason) or (
                "the plant never held all of: gear engaged, off-going clutch open, engine synchronised"
            )
            entry.update(duration_s=None, torque_phase_s=None, inertia_phase_s=None)
        else:
            t_done = float(ts[kc])
            entry["duration_s"] = round(t_done - t_req, 4)
            entry["torque_phase_s"] = round(t_hand - t_touch, 4) if t_hand is not None and t_touch is not None else None
            entry["inertia_phase_s"] = round(t_done - t_hand, 4) if t_hand is not None else None
        t_done_or_end = float(ts[k_stop])
        win = (ts >= t_req) & (ts <= t_done_or_end + 0.1)
        entry["peak_jerk_mps3"] = round(float(np.max(np.abs(jerk[w0:w1][win]))) if win.any() else 0.0, 3)
        # torque hole: output torque against the line from the old gear's steady value to the new one's, so that
        # the gear step is not counted as a hole (a perfect shift scores 1.0)
        tout = truth["T_Output"][w0:w1]
        before = (ts >= t_req - j.steady_s) & (ts < t_req)
        after = (ts >= t_done_or_end) & (ts < t_done_or_end + j.steady_s)
        ratio = None
        if kc is not None and before.any() and after.any():
            t_b, t_a = float(np.mean(tout[before])), float(np.mean(tout[after]))
            if min(t_b, t_a) > j.min_drive_nm:
                # the shift's own samples, up to (not including) its completion: the lock-up's transient after
                # it (the engine's inertia torque ends, the half-shafts ring) is the jerk KPI's, and whether a
                # 10 ms truth sample lands just before or after the lock must not move the hole
                sel = (ts >= t_req) & (ts < t_done_or_end)
                ref = t_b + (t_a - t_b) * (ts[sel] - t_req) / max(t_done_or_end - t_req, dt)
                ratio = round(float(np.min(tout[sel] / ref)), 4)
        entry["min_output_torque_ratio"] = ratio
        if truth2 is not None and len(truth2["t"]) > 1:
            for k in (1, 2):
                e = truth2[f"E_Slip{k}"]
                e0 = _interp(np.array([t_req]), truth2["t"], e)[0]
                e1 = _interp(np.array([t_done_or_end + 0.1]), truth2["t"], e)[0]
                entry[f"slip_energy_j_K{k}"] = round(float((e1 - e0) % E_SLIP_WRAP), 1)
        if eng is not None:
            entry["engine_rpm_at_request"] = round(float(_interp(np.array([t_req]), eng["t"], eng["n_Engine"])[0]), 1)
        entry.update(_claims(st, i0, t_next, view, on, to, None if kc is None else w0 + kc, hold_n, j))
        out.append(entry)
    return out


def _outcome(dec: dict, st, i0: int, t_next: float, to: int, j: ShiftJudge, view: PlantView, drive) -> dict:
    """A shift the plant never completed: `cancelled` (the controller left it without FINISH: its reason, and
    whether the plant then returned cleanly), `unfinished at end` (still running when a trace ends shortly after
    the request), or `not completed`."""
    t, ph, tgt = st["t"], st["ShiftPhase"].astype(int), st["GearTarget"].astype(int)
    i1 = int(np.searchsorted(t, t_next))
    inside = (ph[i0:i1] >= PRESELECT) & (ph[i0:i1] <= FINISH) & (tgt[i0:i1] == to)
    left = np.flatnonzero(~inside)
    claimed = bool(np.any(ph[i0:i1][inside] == FINISH))
    if not len(left) and i1 < len(t):  # the next request follows at once: a new target
        left = np.array([i1 - i0])
    if claimed or not len(left):
        t_end = float(t[-1])
        if not claimed and i1 >= len(t) and t_end - float(t[i0]) < j.unfinished_s:
            return {"outcome": "unfinished at end"}
        return {"outcome": "not completed"}
    i_leave = i0 + int(left[0])
    t_leave = float(t[i_leave]) if i_leave < len(t) else float(t[-1])
    reason = _cancel_reason(dec, st, i_leave, t_leave, t_next, to, j)
    # what the plant did after: the old gear driving, the next request's gear, or neutral (both clutches open)
    k = int(np.searchsorted(view.t, t_leave))
    k1 = int(np.searchsorted(view.t, t_leave + j.cancel_settle_s, side="right"))
    frm = int(drive[max(int(np.searchsorted(view.t, float(t[i0]))) - 1, 0)])
    nxt = int(tgt[i1]) if i1 < len(t) and t_next < t_leave + j.cancel_settle_s else -1
    d = drive[k:k1]
    neutral = (view.cap[1][k:k1] <= j.open_nm) & (view.cap[2][k:k1] <= j.open_nm)
    after = None
    for name, cond in (
        (f"back in {GEAR_NAMES.get(frm, frm)}", (d == frm) & (frm > 0)),
        (f"in {GEAR_NAMES.get(nxt, nxt)} of the next request", d == nxt),
        ("neutral (both clutches open)", neutral),
    ):
        hit = np.flatnonzero(cond)
        if len(hit):
            after = f"{name} {float(view.t[k + hit[0]]) - t_leave:.2f} s after"
            break
    return {
        "outcome": "cancelled",
        "cancelled_at_s": round(t_leave, 4),
        "cancel_reason": reason,
        "after_cancel": after or f"neither the old gear, the next request's nor neutral within {j.cancel_settle_s:g} s",
        "clean_return": after is not None,
    }


def _cancel_reason(dec: dict, st, i_leave: int, t_leave: float, t_next: float, to: int, j: ShiftJudge) -> str:
    """Why the controller called a shift off, from what it and the driver did at that moment."""
    drv, esc = dec.get("ECM_Driver"), dec.get("ESC_Vehicle")
    at = np.array([t_leave])
    pedal = float(_interp(at, drv["t"], drv["AccelPedal"])[0]) if drv is not None else 0.0
    brake = float(_interp(at, esc["t"], esc["BrakePedal"])[0]) if esc is not None else 0.0
    v = float(_interp(at, esc["t"], esc["v_Vehicle"])[0]) if esc is not None else 0.0
    fault = int(st["TcuFault"][min(i_leave, len(st["t"]) - 1)])
    if t_next - t_leave < 0.05:
        new = int(st["GearTarget"][min(i_leave, len(st["t"]) - 1)])
        kick = pedal >= j.kickdown_pct and 0 < new < to
        return f"new target {GEAR_NAMES.get(new, new)}" + (" (kick-down)" if kick else "")
    if fault:
        return f"TCU fault {TcuFault(fault).name}"
    if brake > j.brake_on_pct:
        return f"the driver braked ({brake:.0f} %, {v:.0f} km/h)"
    return "called off by the controller"


def shift_outcome_text(s: dict) -> str:
    """How a shift the plant did not complete ended: cancelled (why, and what the plant did), unfinished, failed."""
    outcome = s.get("outcome", "not completed")
    if outcome == "cancelled":
        return f"cancelled at {s['cancelled_at_s']:.3f} s ({s['cancel_reason']}): {s['after_cancel']}"
    if outcome == "unfinished at end":
        return "unfinished at the end of the run"
    return f"NOT COMPLETED ({s.get('failure')})"


def _claims(st: dict, i0: int, t_next: float, view: PlantView, on: int, to: int, kc, hold_n: int, j) -> dict:
    """What the controller said (its FINISH phase, its current gear) beside what the plant did."""
    t = st["t"]
    i1 = int(np.searchsorted(t, t_next))  # this shift's status frames: from its request to the next one's
    fin = i0 + np.flatnonzero(st["ShiftPhase"][i0:i1].astype(int) == FINISH)
    res: dict = {"claimed_finish_s": None, "findings": []}
    if len(fin):
        t_fin = float(t[fin[0]])
        res["claimed_finish_s"] = round(t_fin - float(t[i0]), 4)
        slip = float(abs(_interp(np.array([t_fin]), view.t, view.slip[on])[0]))
        res["slip_at_claimed_finish_rpm"] = round(slip, 1)
        if slip > j.sync_band_rpm:
            res["findings"].append(f"claimed FINISH with {slip:.0f} rpm of slip")
        if kc is None:
            res["findings"].append("claimed FINISH but the plant never completed the shift")
        elif t_fin < float(view.t[kc]) - j.sync_hold_s:
            res["findings"].append(f"claimed FINISH {float(view.t[kc]) - t_fin:.3f} s before the plant completed")
    if kc is not None:
        t_check = float(view.t[kc]) + j.sync_hold_s + j.claim_grace_s
        i = int(np.searchsorted(t, t_check))
        if i < len(t) and t[i] < t_next:
            claimed = int(st["GearCurrent"][i])
            # against what the plant then does: still in the new gear (engaged, its clutch closed); a plant that
            # has left it since (the controller opened the clutch to stop) is the next shift's or the criteria's
            k = min(int(np.searchsorted(view.t, float(t[i]))), len(view.t) - 1)
            still_in = int(view.gear[on][k]) == to and float(view.cap[on][k]) > j.open_nm
            if claimed != to and still_in:
                res["findings"].append(
                    f"claimed gear {GEAR_NAMES.get(claimed, claimed)} while the plant has {GEAR_NAMES.get(to)} engaged"
                )
    return res


def engine_stalls(dec: dict) -> dict:
    """{"engine_stalls": n}: times the engine stopped (EngineRunning 1 -> 0) with the ignition on."""
    eng, drv = dec.get("ECM_Engine"), dec.get("ECM_Driver")
    if eng is None or drv is None or len(eng["t"]) < 2 or not len(drv["t"]):
        return {}
    return {"engine_stalls": len(stall_times(eng, drv))}


def clutch_thermal(dec: dict) -> dict:
    """The clutches' temperatures, touch points, friction and wear from the plant's truth frames (HIL_Thermal,
    HIL_Friction); {} for a trace without them."""
    th, fr = dec.get("HIL_Thermal"), dec.get("HIL_Friction")
    if th is None or not len(th["t"]):
        return {}
    res: dict = {
        "housing_degc": {"max": round(float(th["T_Housing"].max()), 2), "end": round(float(th["T_Housing"][-1]), 2)}
    }
    for k in (1, 2):
        temp, touch = th[f"T_Plate{k}"], th[f"s_Touch{k}"]
        res[f"K{k}"] = {
            "plate_degc": {
                "start": round(float(temp[0]), 2),
                "max": round(float(temp.max()), 2),
                "end": round(float(temp[-1]), 2),
            },
            "touch_point_mm": {
                "start": round(float(touch[0]) * 1e3, 4),
                "min": round(float(touch.min()) * 1e3, 4),
                "max": round(float(touch.max()) * 1e3, 4),
            },
        }
        if fr is not None and len(fr["t"]):
            res[f"K{k}"]["mu"] = {
                "min": round(float(fr[f"Mu_K{k}"].min()), 4),
                "max": round(float(fr[f"Mu_K{k}"].max()), 4),
            }
            res[f"K{k}"]["wear_mm_end"] = round(float(fr[f"Wear{k}"][-1]) * 1e3, 5)
    return res


RAIL_COMMANDS = ("S_GA1", "S_GA2", "S_GA3", "S_GA4")


def _reversals(cmd: np.ndarray) -> int:
    """How often a command changed sign (zeros between skipped): a position loop that hunts reverses its rail
    hundreds of times a run, each reversal a stroke of oil from the supply."""
    s = np.sign(cmd)
    s = s[s != 0]
    return int(np.sum(s[1:] != s[:-1]))


def run_summary(dec: dict) -> dict:
    """Top-level figures of the up-shift acceptance: final gear, pressures, capacity tracking."""
    res: dict = {}
    st = dec.get("TCU_Status")
    truth = dec.get("HIL_Truth")
    if truth is not None and len(truth["t"]):
        res["final_gear"] = GEAR_NAMES.get(int(PlantView(dec).driving_gear()[-1]), "?")  # the plant's
    if st is not None and len(st["t"]):
        res["final_gear_claimed"] = GEAR_NAMES.get(int(st["GearCurrent"][-1]), "?")  # the controller's
    sup = dec.get("MECH_Supply")
    if sup is not None and len(sup["t"]):
        p = sup["p_Supply"]
        up = np.flatnonzero(p >= 50.0)
        if len(up):
            after = p[up[0] :]
            res["supply_pressure_bar"] = {
                "min": round(float(after.min()), 3),
                "max": round(float(after.max()), 3),
                "startup_s": round(float(sup["t"][up[0]]), 3),
            }
        res["reduced_pressure_bar"] = {
            f"K{k}": {
                "min": round(float(sup[f"p_Red{k}"][up[0] :].min()), 3) if len(up) else None,
                "max": round(float(sup[f"p_Red{k}"].max()), 3),
            }
            for k in (1, 2)
        }
    res.update(engine_stalls(dec))
    gc = dec.get("TCU_GearCmd")
    if gc is not None and len(gc["t"]):
        res["rail_command_reversals"] = {name: _reversals(gc[name]) for name in RAIL_COMMANDS if name in gc}
    cl = dec.get("MECH_Clutch")
    if cl is not None and len(cl["t"]):
        res["cylinder_pressure_bar"] = {f"K{k}": round(float(cl[f"p_Cyl{k}"].max()), 3) for k in (1, 2)}
    truth = dec.get("HIL_Truth")
    if st is not None and truth is not None and len(truth["t"]) and len(st["t"]):
        rms = {}
        for k in (1, 2):
            active = st[f"PhaseK{k}"] == ClutchPhase.ACTIVE
            if active.sum() < 2:
                rms[f"K{k}"] = None
                continue
            cap = _interp(st["t"][active], truth["t"], truth[f"T_C{k}_Cap"])
            err = st[f"T_C{k}_Target"][active] - cap
            rms[f"K{k}"] = round(float(np.sqrt(np.mean(err * err))), 3)
        res["capacity_tracking_rms_nm"] = rms
    return res


def e2e_classify(data_id: int, data: np.ndarray, dlc: np.ndarray, max_delta: int = DEFAULT_MAX_DELTA) -> dict:
    """What hil.can.e2e.E2EChecker would say of each frame in turn, counted, for all frames at once: the CRC
    byte by byte over the columns; the alive counter of the frames with a good CRC against the one before
    (the first is accepted as it comes, a resynchronisation; a bad CRC leaves the counter chain alone)."""
    n = len(dlc)
    width = data.shape[1] if data.ndim == 2 else 0
    good = crc_ok(data_id, data, dlc)
    counter = (data[good, 1] & 0x0F).astype(np.int16) if width > 1 else np.zeros(0, np.int16)
    delta = (counter[1:] - counter[:-1]) % COUNTER_MODULO
    repeated, wrong = int(np.sum(delta == 0)), int(np.sum(delta > max_delta))
    return {
        E2EStatus.OK.value: len(counter) - repeated - wrong,
        E2EStatus.REPEATED.value: repeated,
        E2EStatus.WRONGSEQUENCE.value: wrong,
        E2EStatus.WRONGCRC.value: n - len(counter),
    }


def e2e_stats(contract: Contract, trace: Trace) -> dict:
    """Per protected message: how many frames a receiver would classify OK / REPEATED / WRONGSEQUENCE / WRONGCRC."""
    out = {}
    for spec in contract.messages.values():
        fr = trace.frames.get(spec.frame_id)
        if spec.e2e_data_id is None or fr is None:
            continue
        out[spec.name] = e2e_classify(spec.e2e_data_id, fr.data, fr.dlc)
    return out


def sync_time_axis(contract: Contract, trace: Trace, speed: float = 1.0) -> dict | None:
    """A trace of a synchronised run (it has HIL_SyncStep frames) put on the plant's time axis, in place.

    A frame belongs to the step of the last HIL_SyncStep before it (hil.runtime.sync: the participants' and the
    master's frames of step k follow HIL_SyncStep(k)), so it gets that step's time, as in the lockstep
    virtual trace. Where the steps jump (the master ran free after losing its participant) the time in
    between is interpolated over the wall clock. Returns None for a trace without sync frames.
    """
    spec = contract.messages.get("HIL_SyncStep")
    fr = trace.frames.get(spec.frame_id) if spec is not None else None
    if spec is None or fr is None or not len(fr.t):
        return None
    ok = fr.dlc == spec.length
    v = decode_frames(contract, Frames(fr.t[ok], fr.data[ok], fr.dlc[ok]), spec.frame_id)
    tw = v["t"]
    us = (v["SyncStep"] * v["SyncStepSize"]).astype(np.int64)  # each step's start in us
    ts = us // 1_000_000 + (us % 1_000_000) / 1e6  # the arithmetic of the trace reader on the lockstep trace
    if not len(tw):
        return None
    dt = float(np.median(v["SyncStepSize"])) / 1e6
    jump = np.r_[np.diff(ts) > 1.5 * dt, False]  # after this step the master ran free until the next one
    for f in trace.frames.values():
        if not len(f.t):
            continue
        i = np.clip(np.searchsorted(tw, f.t, side="right") - 1, 0, len(tw) - 1)
        t = ts[i].copy()
        j = jump[i]
        if j.any():
            i1 = i[j] + 1
            frac = (f.t[j] - tw[i[j]]) / (tw[i1] - tw[i[j]])
            t[j] += np.clip(frac, 0.0, 1.0) * (ts[i1] - ts[i[j]])
        last = f.t > tw[-1]  # after the final step (END): wall time at the run's speed
        t[last] += (f.t[last] - tw[-1]) * speed
        f.t = t
    return {"steps": int(np.sum(v["SyncState"] == 0)), "free_running_stretches": int(jump.sum())}


def _finite_times(f: Frames) -> np.ndarray:
    """An ID's times without the NaN of untimed lines (the screen format): a copy only when there are some."""
    finite = np.isfinite(f.t)
    return f.t if bool(finite.all()) else f.t[finite]


def _merged_times(trace: Trace, chunks: int = 32):
    """All frames' finite times in order, as consecutive sorted pieces: memory for one piece, not for every frame
    of a long trace at once. Each ID's times are cut at the same edges (they are in time order, as a recorder
    writes them; a trace where an ID's are not is merged in one piece)."""
    ts = [t for t in map(_finite_times, trace.frames.values()) if len(t)]
    if not ts:
        return
    if not all(bool(np.all(t[1:] >= t[:-1])) for t in ts):
        yield np.sort(np.concatenate(ts))
        return
    edges = np.linspace(min(float(t[0]) for t in ts), max(float(t[-1]) for t in ts), chunks + 1)
    edges[-1] = np.inf
    for a, b in zip(edges[:-1], edges[1:]):
        part = [t[np.searchsorted(t, a) : np.searchsorted(t, b)] for t in ts]
        part = [p for p in part if len(p)]
        if part:
            yield np.sort(np.concatenate(part))


def _spacings(trace: Trace):
    """(times, spacing to the frame before) piece by piece over the merged times (see _merged_times)."""
    prev = None
    for t in _merged_times(trace):
        base = t if prev is None else np.r_[prev, t]
        yield base[:-1], np.diff(base)
        prev = t[-1]


def remove_bus_pauses(trace: Trace, min_pause_s: float) -> dict:
    """Close every bus-wide silence longer than `min_pause_s` (shifts later frames back), in place.

    A gap in one sender's frames while others go on is a timeout; silence of every sender at once is a
    pause of the whole emulator (a stalled machine or VM, which the real-time runner's stall guard turns
    into paused simulated time) or of the recorder, and is reported as such instead of as timeouts.
    """
    starts_l, gaps_l = [], []
    for t, d in _spacings(trace):
        idx = np.nonzero(d > min_pause_s)[0]
        starts_l.append(t[idx])
        gaps_l.append(d[idx])
    if not sum(len(x) for x in starts_l):
        return {"count": 0, "total_s": 0.0}
    starts, gaps = np.concatenate(starts_l), np.concatenate(gaps_l)  # last frame before each pause, its length
    # leave a typical inter-frame spacing (the median of the whole trace) in place of the silence
    cut = gaps - float(np.median(np.concatenate([d for _, d in _spacings(trace)])))
    shift = np.concatenate([[0.0], np.cumsum(cut)])
    for f in trace.frames.values():
        if len(f.t):
            f.t = f.t - shift[np.searchsorted(starts, f.t, side="left")]
    return {"count": int(len(starts)), "total_s": round(float(cut.sum()), 4)}


def timing_stats(contract: Contract, trace: Trace) -> dict:
    """Per message: count, mean period, period jitter against the DBC cycle time, gaps over the timeout, DLC errors."""
    out = {}
    for spec in contract.messages.values():
        fr = trace.frames.get(spec.frame_id)
        if fr is None:
            out[spec.name] = {"count": 0}
            continue
        d = np.diff(_finite_times(fr))
        cyc = spec.cycle_ms / 1000.0
        ent = {"count": int(len(fr.t)), "cycle_ms": spec.cycle_ms, "dlc_mismatch": int(np.sum(fr.dlc != spec.length))}
        if len(d) and not spec.event:  # event frames (the sync pair) have no cycle to be late against
            mean_ms = round(float(d.mean()) * 1000.0, 4)
            gaps = int(np.sum(d > spec.timeout_ms / 1000.0)) if spec.timeout_ms else None
            jit = d  # in place from here: the periods become their jitter, ms
            jit -= cyc
            np.abs(jit, out=jit)
            jit *= 1000.0
            p50, p99 = np.percentile(jit, [50, 99])
            ent.update(
                mean_period_ms=mean_ms,
                jitter_ms={"p50": round(float(p50), 4), "p99": round(float(p99), 4), "max": round(float(jit.max()), 4)},
            )
            if gaps is not None:
                ent["gaps_over_timeout"] = gaps
        out[spec.name] = ent
    return out


def bus_load(contract: Contract, trace: Trace, bitrate: int | None = None, window_s: float = 0.1) -> dict:
    """Worst-case-stuffing bus load per window and its peak (summed ID by ID: no copy of every frame at once)."""
    bitrate = bitrate or contract.bitrate
    lo, hi, total_bits = math.inf, -math.inf, 0.0
    for t in map(_finite_times, trace.frames.values()):
        if len(t):
            lo, hi = min(lo, float(t.min())), max(hi, float(t.max()))
    if lo > hi:
        return {"bitrate": bitrate, "mean": 0.0, "peak": 0.0}
    t0, t1 = lo, hi
    nwin = max(1, int(math.ceil((t1 - t0) / window_s)))
    per = np.zeros(nwin)
    for fid, fr in trace.frames.items():
        table = np.array([frame_bits(n, fid > 0x7FF) for n in range(65)], dtype=float)
        ok = np.isfinite(fr.t)
        bits = table[np.clip(fr.dlc[ok], 0, 64)]
        idx = np.minimum(((fr.t[ok] - t0) / window_s).astype(int), nwin - 1)
        per += np.bincount(idx, weights=bits, minlength=nwin)
        total_bits += float(bits.sum())
    per /= window_s * bitrate
    total = total_bits / (max(t1 - t0, window_s) * bitrate)
    return {
        "bitrate": bitrate,
        "window_s": window_s,
        "mean": round(float(total), 4),
        "peak": round(float(per.max()), 4),
        "t0": float(t0),
        "series": [round(float(x), 4) for x in per],
    }


def health(dec: dict) -> dict:
    """Last values of the emulator health pages."""
    h = dec.get("HIL_Health")
    if h is None:
        return {}
    if hasattr(h, "tail"):  # a long trace's last pages only: every page comes every 5 frames
        h = h.tail(1000)
    out = {}
    for name, arr in h.items():
        if name in ("t", "HealthPage"):
            continue
        vals = arr[np.isfinite(arr)]
        if len(vals):
            out[name] = float(vals[-1])
    return out


def valve_latency(dec: dict, step: float = 0.2, dp_bar: float = 0.1, window_s: float = 0.1) -> dict:
    """Per clutch: time from a valve command step (|dS| >= step between two frames) to the first
    cylinder-pressure sample that moved by dp_bar, in ms (median, max, count)."""
    cmd, cl = dec.get("TCU_ClutchCmd"), dec.get("MECH_Clutch")
    out = {}
    if cmd is None or cl is None or len(cmd["t"]) < 2 or len(cl["t"]) < 2:
        return out
    for k in (1, 2):
        s, tc = cmd[f"S_CCV{k}"], cmd["t"]
        p, tp = cl[f"p_Cyl{k}"], cl["t"]
        ds = np.diff(s)
        steps = np.flatnonzero(np.abs(ds, out=ds) >= step) + 1
        del ds
        lat = []
        last = -np.inf
        for i in steps:
            t0 = tc[i]
            if t0 - last < window_s:  # one event per burst of changes
                continue
            last = t0
            j0 = np.searchsorted(tp, t0)
            if j0 >= len(tp):
                continue
            p0 = p[j0 - 1] if j0 > 0 else p[j0]
            j1 = int(np.searchsorted(tp, t0 + window_s, side="right"))
            hit = np.flatnonzero(np.abs(p[j0:j1] - p0) >= dp_bar)
            if len(hit):
                lat.append((tp[j0 + hit[0]] - t0) * 1000.0)
        out[f"K{k}"] = (
            {"median_ms": round(float(np.median(lat)), 3), "max_ms": round(float(np.max(lat)), 3), "events": len(lat)}
            if lat
            else {"events": 0}
        )
    return out


def cycle_following(dec: dict, name: str, speed_t: np.ndarray, speed_v: np.ndarray, tol_kmh: float = 2.0) -> dict:
    """How closely the vehicle speed in the trace followed a drive cycle (regulation band +-2 km/h)."""
    v = dec.get("ESC_Vehicle")
    if v is None or len(v["t"]) < 2:
        return {"name": name}
    t = v["t"] - v["t"][0]
    sel = t <= speed_t[-1]
    err = v["v_Vehicle"][sel] - np.interp(t[sel], speed_t, speed_v)
    dist = float(np.trapezoid(np.maximum(v["v_Vehicle"][sel], 0.0) / 3.6, t[sel]) / 1000.0)
    return {
        "name": name,
        "within_2kmh_fraction": round(float(np.mean(np.abs(err) <= tol_kmh)), 4),
        "max_error_kmh": round(float(np.max(np.abs(err))), 3),
        "rms_error_kmh": round(float(np.sqrt(np.mean(err * err))), 3),
        "distance_km": round(dist, 3),
        # the cycle's own distance over the same time span (the whole cycle for a full run)
        "cycle_distance_km": round(float(np.trapezoid(np.interp(t[sel], speed_t, speed_v) / 3.6, t[sel]) / 1000.0), 3),
    }


def _stall_note(report: dict) -> str:
    """What broke the timing margin in a run of two processes: the first timeout, each process's worst lateness
    and its stalls (from their statistics), so that a failure on a loaded host names its cause."""
    parts = []
    for role in ("plant", "tcu"):
        st = report.get(f"{role}_stats") or {}
        if not st:
            continue
        first = st.get("timeout_events") or []
        head = f"{role}: worst lateness {st.get('worst_lateness_us', 0) / 1000:.1f} ms, stalls {st.get('stalls', 0)}"
        if first:
            head += f", first timeout {first[0][1]} at {first[0][0]:.3f} s"
        parts.append(head)
    return f" ({'; '.join(parts)})" if parts else ""


def acceptance(report: dict, criteria: dict, judge_shifts: bool = True) -> dict:
    """Pass/fail of a run from its plant-side figures: the scenario's [acceptance] criteria, plus what every run
    must show (no failed safety criterion, E2E error, timeout, non-finite plant output, missing statistics or
    unconfirmed claim). `judge_shifts` False: a shift that did not complete is no failure by itself (a run with a
    fault, judged by its safety)."""
    fails: list[str] = []
    shifts_ = report.get("shifts", [])
    for s in shifts_:
        name = f"{s['from_gear']}->{s['to_gear']} at {s['t_request_s']:.3f} s"
        outcome = s.get("outcome", "completed" if s["completed"] else "not completed")
        if judge_shifts and outcome == "not completed":
            fails.append(f"shift {name} not completed: {s.get('failure')}")
        elif judge_shifts and outcome == "cancelled" and not s["clean_return"]:
            fails.append(f"shift {name} cancelled ({s['cancel_reason']}): {s['after_cancel']}")
        for f in s.get("findings", []):
            fails.append(f"shift {name}: the controller {f}")
    want = criteria.get("shifts")
    if want is not None:
        got = [f"{s['from_gear']}-{s['to_gear']}" for s in shifts_ if s["completed"]]
        if got != list(want):
            fails.append(f"completed shifts {got}, wanted {list(want)}")
    done = [s for s in shifts_ if s["completed"]]
    for key, field, worse in (
        ("max_shift_s", "duration_s", lambda v, lim: v > lim),
        ("max_prefill_s", "prefill_s", lambda v, lim: v > lim),
        ("min_torque_ratio", "min_output_torque_ratio", lambda v, lim: v < lim),
        ("max_jerk_mps3", "peak_jerk_mps3", lambda v, lim: v > lim),
    ):
        if key not in criteria:
            continue
        for s in done:
            v = s.get(field)
            if v is None and key != "min_torque_ratio":  # (a coast shift has no torque ratio)
                fails.append(f"shift {s['from_gear']}->{s['to_gear']}: no {field}")
            elif v is not None and worse(v, criteria[key]):
                fails.append(f"shift {s['from_gear']}->{s['to_gear']}: {field} {v} against {criteria[key]}")
    if "final_gear" in criteria and report.get("final_gear") != str(criteria["final_gear"]):
        fails.append(f"final gear {report.get('final_gear')} (the plant's), wanted {criteria['final_gear']}")
    for key in ("e2e_errors", "timeouts", "plant_nonfinite", "held_nan"):
        if report.get(key):
            fails.append(f"{key}: {report[key]}" + (_stall_note(report) if key == "timeouts" else ""))
    fails.extend(report.get("run_failures", []))
    fails.extend(safety_failures(report.get("safety", {})))
    return {"passed": not fails, "failures": fails}
