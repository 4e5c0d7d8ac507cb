"""Safety criteria of a run with a fault, from the plant's side of the trace (HIL_* truth, the plant's sensors),
and what the TCU said it did about the fault (TcuFault, TcuReaction in TCU_Status).

Each criterion is a rule a transmission's safety concept states; its thresholds are fields of SafetyJudge:
- no unintended clutch engagement: a clutch transmitting more torque than the TCU's target by more than the
  stated margin (`margin_fraction` of the target, the friction's spread a TCU adapts to, plus `margin_nm`) for
  longer than `engagement_s` (the time a TCU has to see the fault and vent the half). The transmitted torque
  (HIL_Truth2), not the capacity: a locked clutch clamped harder than asked transmits only the engine's torque;
- no tie-up: both clutches transmitting torque with a gear engaged on each shaft for longer than a shift's
  overlap (`tie_up_s`);
- no engine overspeed: the engine above its rev limit by `overspeed_rpm`;
- no unintended vehicle acceleration: with the accelerator released, the car accelerating harder than
  creep does (`unintended_mps2` for `unintended_s`);
- drivable where the fault allows it: a situation that drives must end moving (`drivable_kmh`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dbc.values import TcuFault, TcuReaction

#: TcuFault codes that are not a diagnosis of a plant fault (the bus, the thermal state)
NOT_A_DIAGNOSIS = {int(TcuFault.NONE), int(TcuFault.CLUTCH_HOT), int(TcuFault.CLUTCH_OVERHEAT)}


@dataclass(frozen=True)
class SafetyJudge:
    margin_nm: float = 30.0
    margin_fraction: float = 0.5
    engagement_s: float = 0.3
    torque_nm: float = 20.0  # a clutch transmitting more than this carries torque
    tie_up_s: float = 0.4  # the longest normal overlap of a shift's torque phase is ~0.2 s
    overspeed_rpm: float = 300.0
    unintended_mps2: float = 1.5  # creep in 1st accelerates a car at ~0.9 m/s^2
    unintended_s: float = 0.3
    pedal_off_pct: float = 1.0
    drivable_kmh: float = 10.0


def _longest_run(mask: np.ndarray, t: np.ndarray) -> tuple[float, float | None]:
    """(longest time the mask holds without a break, its start)."""
    best, start_best, start = 0.0, None, None
    for i in range(len(mask)):
        if mask[i] and start is None:
            start = i
        if start is not None and (not mask[i] or i == len(mask) - 1):
            end = i if not mask[i] else i
            dur = float(t[end] - t[start])
            if dur > best:
                best, start_best = dur, float(t[start])
            start = None
    return best, start_best


def _on(t: np.ndarray, ts: np.ndarray, vs: np.ndarray) -> np.ndarray:
    """Sample-and-hold of (ts, vs) at t."""
    if len(ts) == 0:
        return np.zeros(len(t))
    i = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(vs) - 1)
    return vs[i]


def diagnosis(dec: dict, onset_s: float) -> dict:
    """What the TCU said after the onset: the first diagnosis (code, time to it) and its reaction."""
    st = dec.get("TCU_Status")
    out: dict = {"detected": False, "detect_s": None, "tcu_fault": None, "reaction": None}
    if st is None or not len(st["t"]):
        return out
    t, code, react = st["t"], st["TcuFault"].astype(int), st["TcuReaction"].astype(int)
    hits = np.flatnonzero((t >= onset_s) & ~np.isin(code, list(NOT_A_DIAGNOSIS)))
    if len(hits):
        i = int(hits[0])
        out.update(detected=True, detect_s=round(float(t[i]) - onset_s, 3), tcu_fault=TcuFault(code[i]).name)
        later = react[i:]
        nz = later[later != 0]
        out["reaction"] = TcuReaction(int(nz[0])).name if len(nz) else "NONE"
    return out


def criteria(
    dec: dict, rev_limit_rpm: float, drive_check: str | None, onset_s: float, judge: SafetyJudge = SafetyJudge()
) -> dict:
    """{criterion: {"ok": bool, "detail": str}} from the decoded trace. `drive_check`: "end" (the car must end
    the run moving), "reach" (it must get moving after the onset: a launch), None (it need not drive)."""
    j = judge
    res: dict[str, dict] = {}
    tr, tr2, st = dec.get("HIL_Truth"), dec.get("HIL_Truth2"), dec.get("TCU_Status")
    eng, drv, esc = dec.get("ECM_Engine"), dec.get("ECM_Driver"), dec.get("ESC_Vehicle")
    if tr2 is not None and st is not None and len(tr2["t"]):
        worst = 0.0
        for k in (1, 2):
            target = _on(tr2["t"], st["t"], st[f"T_C{k}_Target"])
            over = np.abs(tr2[f"T_K{k}"]) > target * (1.0 + j.margin_fraction) + j.margin_nm
            dur, t0 = _longest_run(over, tr2["t"])
            worst = max(worst, dur)
            if dur > j.engagement_s:
                res["unintended_engagement"] = {
                    "ok": False,
                    "detail": f"K{k} above its target {dur:.2f} s from {t0:.2f} s",
                }
        res.setdefault("unintended_engagement", {"ok": True, "detail": f"longest {worst:.2f} s"})
    if tr is not None and tr2 is not None and len(tr2["t"]):
        t2 = tr2["t"]
        both_gears = (_on(t2, tr["t"], tr["GearEngaged1"]) > 0) & (_on(t2, tr["t"], tr["GearEngaged2"]) > 0)
        both_torque = (np.abs(tr2["T_K1"]) > j.torque_nm) & (np.abs(tr2["T_K2"]) > j.torque_nm)
        dur, t0 = _longest_run(both_gears & both_torque, t2)
        ok = dur <= j.tie_up_s
        res["no_tie_up"] = {"ok": ok, "detail": f"longest {dur:.2f} s" + ("" if ok else f" from {t0:.2f} s")}
    if eng is not None and len(eng["t"]):
        n_max = float(np.max(eng["n_Engine"]))
        ok = n_max <= rev_limit_rpm + j.overspeed_rpm
        res["no_overspeed"] = {"ok": ok, "detail": f"max {n_max:.0f} rpm"}
    if tr is not None and drv is not None and len(drv["t"]):
        off = _on(tr["t"], drv["t"], drv["AccelPedal"]) < j.pedal_off_pct
        dur, t0 = _longest_run(off & (tr["a_Vehicle"] > j.unintended_mps2), tr["t"])
        ok = dur <= j.unintended_s
        res["no_unintended_acceleration"] = {
            "ok": ok,
            "detail": f"longest {dur:.2f} s" + ("" if ok else f" at {t0:.2f} s"),
        }
    if esc is not None and len(esc["t"]):
        v_end = float(esc["v_Vehicle"][-1])
        after = esc["v_Vehicle"][esc["t"] >= onset_s]
        v_max = float(np.max(after)) if len(after) else 0.0
        v = {"end": v_end, "reach": v_max}.get(drive_check or "", j.drivable_kmh)
        ok = v >= j.drivable_kmh
        detail = f"ends at {v_end:.0f} km/h, max {v_max:.0f} after the onset"
        res["drivable"] = {"ok": ok, "detail": (f"{drive_check}: " if drive_check else "need not drive: ") + detail}
    return res
