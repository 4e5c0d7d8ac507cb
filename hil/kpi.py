"""Shift KPIs, bus statistics and E2E results from a decoded trace.

`hil run` writes its report with these same functions on the trace it wrote,
so `hil analyze` on that trace gives the same numbers by construction.
"""

from __future__ import annotations

import math

import numpy as np

from .busload import frame_bits
from .contract import Contract
from .e2e import E2EChecker, E2EStatus
from .trace_reader import Frames, Trace, decode_frames

SHIFT_NONE, PRESELECT, PREFILL, TORQUE, INERTIA, FINISH, LAUNCH = range(7)
GEAR_NAMES = {0: "N", 1: "1", 2: "2", 3: "3", 4: "4", 5: "5", 6: "6", 7: "7", 8: "R"}
E_SLIP_WRAP = 1 << 20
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


def shifts(dec: dict) -> list[dict]:
    """One entry per gear change found in TCU_Status, with the KPIs of issue 4."""
    st, truth, truth2 = dec.get("TCU_Status"), dec.get("HIL_Truth"), dec.get("HIL_Truth2")
    eng = dec.get("ECM_Engine")
    if st is None or len(st["t"]) < 2:
        return []
    t, ph = st["t"], st["ShiftPhase"].astype(int)
    active = (ph >= PRESELECT) & (ph <= FINISH)
    starts = np.flatnonzero(active & ~np.r_[False, active[:-1]])
    out = []
    for i0 in starts:
        rest = np.flatnonzero(~active[i0:])
        i1 = i0 + (rest[0] if len(rest) else len(t) - i0 - 1)
        t_req, t_end = float(t[i0]), float(t[i1])
        fin = np.flatnonzero(ph[i0 : i1 + 1] == FINISH)
        t_sync = float(t[i0 + fin[0]]) if len(fin) else t_end
        frm = int(st["GearCurrent"][i0 - 1]) if i0 > 0 else 0
        to = int(st["GearTarget"][i0])
        reached = bool(len(fin)) or (i1 < len(t) and int(st["GearCurrent"][i1]) == to and not active[i1])
        entry = {
            "from_gear": GEAR_NAMES.get(frm, str(frm)),
            "to_gear": GEAR_NAMES.get(to, str(to)),
            "t_request_s": round(t_req, 4),
            "prefill_s": round(_phase_time(t, ph, t_req, t_end, PREFILL), 4),
            "torque_phase_s": round(_phase_time(t, ph, t_req, t_end, TORQUE), 4),
            "inertia_phase_s": round(_phase_time(t, ph, t_req, t_end, INERTIA), 4),
            "duration_s": round(t_sync - t_req, 4),
            "completed": reached,
        }
        if truth is not None and len(truth["t"]) > 3:
            tt = truth["t"]
            win = (tt >= t_req) & (tt <= t_sync + 0.1)
            before = (tt >= t_req - 0.2) & (tt < t_req)
            a = truth["a_Vehicle"]
            # jerk from a 20 ms central difference: the 10 ms frames quantise a to 1 mm/s^2
            jerk = np.gradient(a, tt) if len(tt) > 2 else np.zeros_like(a)
            kernel = np.ones(3) / 3.0
            jerk = np.convolve(jerk, kernel, mode="same")
            entry["peak_jerk_mps3"] = round(float(np.max(np.abs(jerk[win]))) if win.any() else 0.0, 3)
            t_before = float(np.mean(truth["T_Output"][before])) if before.any() else float("nan")
            t_min = float(np.min(truth["T_Output"][win])) if win.any() else float("nan")
            # a ratio only means something under drive torque: coast shifts (|T| small) report None
            ratio = t_min / t_before if t_before > MIN_DRIVE_TORQUE_NM else float("nan")
            entry["min_output_torque_ratio"] = round(ratio, 4) if math.isfinite(ratio) else None
        if truth2 is not None and len(truth2["t"]) > 1:
            t2 = truth2["t"]
            for k in (1, 2):
                e = truth2[f"E_Slip{k}"]
                e0 = _interp(np.array([t_req]), t2, e)[0]
                e1 = _interp(np.array([t_sync + 0.1]), t2, e)[0]
                entry[f"slip_energy_j_K{k}"] = round(float((e1 - e0) % E_SLIP_WRAP), 1)
        if eng is not None:
            entry["engine_rpm_at_request"] = round(float(_interp(np.array([t_req]), eng["t"], eng["n_Engine"])[0]), 1)
        out.append(entry)
    return out


def engine_stalls(dec: dict) -> dict:
    """{"engine_stalls": n}: times the engine stopped (EngineRunning 1 -> 0) with the ignition on."""
    eng, drv = dec.get("ECM_Engine"), dec.get("ECM_Driver")
    if eng is None or drv is None or len(eng["t"]) < 2 or not len(drv["t"]):
        return {}
    running = eng["EngineRunning"] >= 0.5
    stops = np.flatnonzero(running[:-1] & ~running[1:]) + 1
    ignition = np.interp(eng["t"][stops], drv["t"], drv["Ignition"]) if len(stops) else np.zeros(0)
    return {"engine_stalls": int(np.sum(ignition >= 0.5))}


def run_summary(dec: dict) -> dict:
    """Top-level figures of the up-shift acceptance: final gear, pressures, capacity tracking."""
    res: dict = {}
    st = dec.get("TCU_Status")
    if st is not None and len(st["t"]):
        res["final_gear"] = GEAR_NAMES.get(int(st["GearCurrent"][-1]), "?")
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
    cl = dec.get("MECH_Clutch")
    if cl is not None and len(cl["t"]):
        res["cylinder_pressure_bar"] = {f"K{k}": round(float(cl[f"p_Cyl{k}"].max()), 3) for k in (1, 2)}
    truth = dec.get("HIL_Truth")
    if st is not None and truth is not None and len(truth["t"]) and len(st["t"]):
        rms = {}
        for k in (1, 2):
            active = st[f"PhaseK{k}"] == 2
            if active.sum() < 2:
                rms[f"K{k}"] = None
                continue
            cap = _interp(st["t"][active], truth["t"], truth[f"T_C{k}_Cap"])
            err = st[f"T_C{k}_Target"][active] - cap
            rms[f"K{k}"] = round(float(np.sqrt(np.mean(err * err))), 3)
        res["capacity_tracking_rms_nm"] = rms
    return res


def e2e_stats(contract: Contract, trace: Trace) -> dict:
    """Per protected message: how many frames a receiver would classify OK / REPEATED / WRONGSEQUENCE / WRONGCRC."""
    out = {}
    for spec in contract.messages.values():
        fr = trace.frames.get(spec.frame_id)
        if spec.e2e_data_id is None or fr is None:
            continue
        chk = E2EChecker(spec.e2e_data_id)
        counts = {s.value: 0 for s in E2EStatus if s is not E2EStatus.NONEWDATA}
        for row, dlc in zip(fr.data, fr.dlc):
            counts[chk.check(bytes(row[:dlc])).value] += 1
        out[spec.name] = counts
    return out


def sync_time_axis(contract: Contract, trace: Trace, speed: float = 1.0) -> dict | None:
    """A trace of a synchronised run (it has HIL_SyncStep frames) put on the plant's time axis, in place.

    A frame belongs to the step of the last HIL_SyncStep before it (hil.sync: the participants' and the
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


def remove_bus_pauses(trace: Trace, min_pause_s: float) -> dict:
    """Close every bus-wide silence longer than `min_pause_s` (shifts later frames back), in place.

    A gap in one sender's frames while others go on is a timeout; silence of every sender at once is a
    pause of the whole emulator (a stalled machine or VM, which the real-time runner's stall guard turns
    into paused simulated time) or of the recorder, and is reported as such instead of as timeouts.
    """
    ts = [f.t for f in trace.frames.values() if len(f.t)]
    if not ts:
        return {"count": 0, "total_s": 0.0}
    t = np.sort(np.concatenate(ts))
    t = t[np.isfinite(t)]
    d = np.diff(t)
    idx = np.nonzero(d > min_pause_s)[0]
    if not len(idx):
        return {"count": 0, "total_s": 0.0}
    starts = t[idx]  # last frame before each pause
    cut = d[idx] - np.median(d)  # leave a typical inter-frame spacing in place of the silence
    shift = np.concatenate([[0.0], np.cumsum(cut)])
    for f in trace.frames.values():
        if len(f.t):
            f.t = f.t - shift[np.searchsorted(starts, f.t, side="left")]
    return {"count": int(len(idx)), "total_s": round(float(cut.sum()), 4)}


def timing_stats(contract: Contract, trace: Trace) -> dict:
    """Per message: count, mean period, period jitter against the DBC cycle time, gaps over the timeout, DLC errors."""
    out = {}
    for spec in contract.messages.values():
        fr = trace.frames.get(spec.frame_id)
        if fr is None:
            out[spec.name] = {"count": 0}
            continue
        t = fr.t[np.isfinite(fr.t)]
        d = np.diff(t)
        cyc = spec.cycle_ms / 1000.0
        ent = {"count": int(len(fr.t)), "cycle_ms": spec.cycle_ms, "dlc_mismatch": int(np.sum(fr.dlc != spec.length))}
        if len(d) and not spec.event:  # event frames (the sync pair) have no cycle to be late against
            jit = np.abs(d - cyc) * 1000.0
            ent.update(
                mean_period_ms=round(float(d.mean()) * 1000.0, 4),
                jitter_ms={
                    "p50": round(float(np.percentile(jit, 50)), 4),
                    "p99": round(float(np.percentile(jit, 99)), 4),
                    "max": round(float(jit.max()), 4),
                },
            )
            if spec.timeout_ms:
                ent["gaps_over_timeout"] = int(np.sum(d > spec.timeout_ms / 1000.0))
        out[spec.name] = ent
    return out


def bus_load(contract: Contract, trace: Trace, bitrate: int | None = None, window_s: float = 0.1) -> dict:
    """Worst-case-stuffing bus load per window and its peak."""
    bitrate = bitrate or contract.bitrate
    ts, bits = [], []
    for fid, fr in trace.frames.items():
        ext = fid > 0x7FF
        table = np.array([frame_bits(n, ext) for n in range(65)], dtype=float)
        ts.append(fr.t)
        bits.append(table[np.clip(fr.dlc, 0, 64)])
    if not ts:
        return {"bitrate": bitrate, "mean": 0.0, "peak": 0.0}
    t = np.concatenate(ts)
    b = np.concatenate(bits)
    ok = np.isfinite(t)
    t, b = t[ok], b[ok]
    if not len(t):
        return {"bitrate": bitrate, "mean": 0.0, "peak": 0.0}
    t0, t1 = t.min(), t.max()
    nwin = max(1, int(math.ceil((t1 - t0) / window_s)))
    idx = np.minimum(((t - t0) / window_s).astype(int), nwin - 1)
    per = np.bincount(idx, weights=b, minlength=nwin) / (window_s * bitrate)
    total = b.sum() / (max(t1 - t0, window_s) * bitrate)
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
        steps = np.flatnonzero(np.abs(np.diff(s)) >= step) + 1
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
            sel = (tp >= t0) & (tp <= t0 + window_s) & (np.abs(p - p0) >= dp_bar)
            hit = np.flatnonzero(sel)
            if len(hit):
                lat.append((tp[hit[0]] - t0) * 1000.0)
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
