"""Run KPIs from a decoded trace: what the plant did over the whole run (final gear, pressures, stalls, clutch
temperatures, capacity tracking, valve latency, drive-cycle following, the health pages).

The shift judge is hil.analysis.shifts, the bus statistics hil.analysis.bus_stats, pass/fail
hil.analysis.acceptance.
"""

from __future__ import annotations

import numpy as np

from dbc.names import Msg, Pair, Sig
from dbc.values import ClutchPhase
from hil.analysis.report import Report
from hil.analysis.safety import stall_times
from hil.analysis.shifts import GEAR_NAMES, PlantView, _interp
from hil.traces.reader import Decoded


def engine_stalls(dec: Decoded) -> Report:
    """{"engine_stalls": n}: times the engine stopped (EngineRunning 1 -> 0) with the ignition on."""
    eng, drv = dec.get(Msg.ECM_Engine), dec.get(Msg.ECM_Driver)
    if eng is None or drv is None or len(eng["t"]) < 2 or not len(drv["t"]):
        return {}
    return {"engine_stalls": len(stall_times(eng, drv))}


def clutch_thermal(dec: Decoded) -> dict:
    """The clutches' temperatures, touch points, friction and wear from the plant's truth frames (HIL_Thermal,
    HIL_Friction); {} for a trace without them."""
    th, fr = dec.get(Msg.HIL_Thermal), dec.get(Msg.HIL_Friction)
    if th is None or not len(th["t"]):
        return {}
    res: dict = {
        "housing_degc": {"max": round(float(th[Sig.T_Housing].max()), 2), "end": round(float(th[Sig.T_Housing][-1]), 2)}
    }
    for k in (1, 2):
        temp, touch = th[Pair.T_Plate[k - 1]], th[Pair.s_Touch[k - 1]]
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
                "min": round(float(fr[Pair.Mu_K[k - 1]].min()), 4),
                "max": round(float(fr[Pair.Mu_K[k - 1]].max()), 4),
            }
            res[f"K{k}"]["wear_mm_end"] = round(float(fr[Pair.Wear[k - 1]][-1]) * 1e3, 5)
    return res


RAIL_COMMANDS = (Sig.S_GA1, Sig.S_GA2, Sig.S_GA3, Sig.S_GA4)


def _reversals(cmd: np.ndarray) -> int:
    """How often a command changed sign (zeros between skipped): a position loop that hunts reverses its rail
    hundreds of times a run, each reversal a stroke of oil from the supply."""
    s = np.sign(cmd)
    s = s[s != 0]
    return int(np.sum(s[1:] != s[:-1]))


def run_summary(dec: Decoded) -> Report:
    """Top-level figures of the up-shift acceptance: final gear, pressures, capacity tracking."""
    res: Report = {}
    st = dec.get(Msg.TCU_Status)
    truth = dec.get(Msg.HIL_Truth)
    if truth is not None and len(truth["t"]):
        res["final_gear"] = GEAR_NAMES.get(int(PlantView(dec).driving_gear()[-1]), "?")  # the plant's
    if st is not None and len(st["t"]):
        res["final_gear_claimed"] = GEAR_NAMES.get(int(st[Sig.GearCurrent][-1]), "?")  # the controller's
    sup = dec.get(Msg.MECH_Supply)
    if sup is not None and len(sup["t"]):
        p = sup[Sig.p_Supply]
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
                "min": round(float(sup[Pair.p_Red[k - 1]][up[0] :].min()), 3) if len(up) else None,
                "max": round(float(sup[Pair.p_Red[k - 1]].max()), 3),
            }
            for k in (1, 2)
        }
    res.update(engine_stalls(dec))
    gc = dec.get(Msg.TCU_GearCmd)
    if gc is not None and len(gc["t"]):
        res["rail_command_reversals"] = {name: _reversals(gc[name]) for name in RAIL_COMMANDS if name in gc}
    cl = dec.get(Msg.MECH_Clutch)
    if cl is not None and len(cl["t"]):
        res["cylinder_pressure_bar"] = {f"K{k}": round(float(cl[Pair.p_Cyl[k - 1]].max()), 3) for k in (1, 2)}
    truth = dec.get(Msg.HIL_Truth)
    if st is not None and truth is not None and len(truth["t"]) and len(st["t"]):
        rms: dict[str, float | None] = {}
        for k in (1, 2):
            active = st[Pair.PhaseK[k - 1]] == ClutchPhase.ACTIVE
            if active.sum() < 2:
                rms[f"K{k}"] = None
                continue
            cap = _interp(st["t"][active], truth["t"], truth[Pair.T_C_Cap[k - 1]])
            err = st[Pair.T_C_Target[k - 1]][active] - cap
            rms[f"K{k}"] = round(float(np.sqrt(np.mean(err * err))), 3)
        res["capacity_tracking_rms_nm"] = rms
    return res


def health(dec: Decoded) -> dict:
    """Last values of the emulator health pages."""
    h = dec.get(Msg.HIL_Health)
    if h is None:
        return {}
    if hasattr(h, "tail"):  # a long trace's last pages only: every page comes every 5 frames
        h = h.tail(1000)
    out = {}
    for name, arr in h.items():
        if name in ("t", Sig.HealthPage):
            continue
        vals = arr[np.isfinite(arr)]
        if len(vals):
            out[name] = float(vals[-1])
    return out


def valve_latency(dec: Decoded, step: float = 0.2, dp_bar: float = 0.1, window_s: float = 0.1) -> dict:
    """Per clutch: time from a valve command step (|dS| >= step between two frames) to the first
    cylinder-pressure sample that moved by dp_bar, in ms (median, max, count)."""
    cmd, cl = dec.get(Msg.TCU_ClutchCmd), dec.get(Msg.MECH_Clutch)
    out: dict[str, dict] = {}
    if cmd is None or cl is None or len(cmd["t"]) < 2 or len(cl["t"]) < 2:
        return out
    for k in (1, 2):
        s, tc = cmd[Pair.S_CCV[k - 1]], cmd["t"]
        p, tp = cl[Pair.p_Cyl[k - 1]], cl["t"]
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


def cycle_following(dec: Decoded, name: str, speed_t: np.ndarray, speed_v: np.ndarray, tol_kmh: float = 2.0) -> dict:
    """How closely the vehicle speed in the trace followed a drive cycle (regulation band +-2 km/h)."""
    v = dec.get(Msg.ESC_Vehicle)
    if v is None or len(v["t"]) < 2:
        return {"name": name}
    t = v["t"] - v["t"][0]
    sel = t <= speed_t[-1]
    err = v[Sig.v_Vehicle][sel] - np.interp(t[sel], speed_t, speed_v)
    dist = float(np.trapezoid(np.maximum(v[Sig.v_Vehicle][sel], 0.0) / 3.6, t[sel]) / 1000.0)
    return {
        "name": name,
        "within_2kmh_fraction": round(float(np.mean(np.abs(err) <= tol_kmh)), 4),
        "max_error_kmh": round(float(np.max(np.abs(err))), 3),
        "rms_error_kmh": round(float(np.sqrt(np.mean(err * err))), 3),
        "distance_km": round(dist, 3),
        # the cycle's own distance over the same time span (the whole cycle for a full run)
        "cycle_distance_km": round(float(np.trapezoid(np.interp(t[sel], speed_t, speed_v) / 3.6, t[sel]) / 1000.0), 3),
    }
