"""Run KPIs from a decoded trace: what the plant did over the whole run (final gear, pressures, stalls, clutch
temperatures, capacity tracking, valve latency, drive-cycle following, the health pages).

The shift judge is hil.analysis.shifts, the bus statistics hil.analysis.bus_stats, pass/fail
hil.analysis.acceptance.
"""

from __future__ import annotations

import numpy as np

from dbc.names import Msg, Pair, Sig
from dbc.values import ClutchPhase
from hil.analysis.merge import WHOLE, core_slice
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


def run_summary(dec: Decoded) -> Report:
    """Top-level figures of the up-shift acceptance: final gear, pressures, capacity tracking."""
    acc = RunSummary()
    acc.feed(dec, WHOLE, final=True)
    return acc.result()


class RunSummary:
    """run_summary fed window by window (hil.analysis.windowed), each window's core samples only, in time order;
    fed the whole trace at once, it is run_summary."""

    def __init__(self) -> None:
        self.final: Report = {}
        self.have: set[str] = set()
        self.startup_s: float | None = None  # the supply first at 50 bar: the pressures count from then
        self.supply = [np.inf, -np.inf]
        self.red_min = {1: np.inf, 2: np.inf}
        self.red_max = {1: -np.inf, 2: -np.inf}
        self.eng_samples = 0
        self.stalls = 0
        self.signs: dict[str, float] = {}  # each rail command's last non-zero sign so far
        self.reversals: dict[str, int] = {}
        self.cylinder = {1: -np.inf, 2: -np.inf}
        self.cap_sq = {1: 0.0, 2: 0.0}
        self.cap_n = {1: 0, 2: 0}

    def feed(self, dec: Decoded, core: tuple[float, float], final: bool) -> None:
        st, truth = dec.get(Msg.TCU_Status), dec.get(Msg.HIL_Truth)
        if final:  # the plant's and the controller's last word
            if truth is not None and len(truth["t"]):
                self.final["final_gear"] = GEAR_NAMES.get(int(PlantView(dec).driving_gear()[-1]), "?")
            if st is not None and len(st["t"]):
                self.final["final_gear_claimed"] = GEAR_NAMES.get(int(st[Sig.GearCurrent][-1]), "?")
        sup = dec.get(Msg.MECH_Supply)
        if sup is not None and len(sup["t"]):
            self.have.add(Msg.MECH_Supply)
            self._pressures(sup, core)
        eng, drv = dec.get(Msg.ECM_Engine), dec.get(Msg.ECM_Driver)
        if eng is not None and drv is not None and len(drv["t"]) and len(eng["t"]):
            self.have.add("stalls")
            self.eng_samples += len(eng["t"][core_slice(eng["t"], core)])
            self.stalls += sum(1 for x in stall_times(eng, drv) if core[0] <= x < core[1])
        gc = dec.get(Msg.TCU_GearCmd)
        if gc is not None and len(gc["t"]):
            c = core_slice(gc["t"], core)
            for name in RAIL_COMMANDS:
                if name in gc:
                    self._reversals(name, gc[name][c])
        cl = dec.get(Msg.MECH_Clutch)
        if cl is not None and len(cl["t"]):
            self.have.add(Msg.MECH_Clutch)
            c = core_slice(cl["t"], core)
            for k in (1, 2):
                p = cl[Pair.p_Cyl[k - 1]][c]
                if len(p):
                    self.cylinder[k] = max(self.cylinder[k], float(p.max()))
        if st is not None and truth is not None and len(truth["t"]) and len(st["t"]):
            self.have.add("capacity")
            c = core_slice(st["t"], core)
            for k in (1, 2):
                active = st[Pair.PhaseK[k - 1]][c] == ClutchPhase.ACTIVE
                cap = _interp(st["t"][c][active], truth["t"], truth[Pair.T_C_Cap[k - 1]])
                err = st[Pair.T_C_Target[k - 1]][c][active] - cap
                self.cap_sq[k] += float(np.add.reduce(err * err))
                self.cap_n[k] += int(active.sum())

    def _pressures(self, sup, core: tuple[float, float]) -> None:
        c = core_slice(sup["t"], core)
        p = sup[Sig.p_Supply][c]
        red = {k: sup[Pair.p_Red[k - 1]][c] for k in (1, 2)}
        for k in (1, 2):
            if len(red[k]):
                self.red_max[k] = max(self.red_max[k], float(red[k].max()))
        i0 = 0
        if self.startup_s is None:
            up = np.flatnonzero(p >= 50.0)
            if not len(up):
                return
            i0 = int(up[0])
            self.startup_s = float(sup["t"][c][i0])
        if len(p) > i0:
            self.supply = [min(self.supply[0], float(p[i0:].min())), max(self.supply[1], float(p[i0:].max()))]
            for k in (1, 2):
                self.red_min[k] = min(self.red_min[k], float(red[k][i0:].min()))

    def _reversals(self, name: str, cmd: np.ndarray) -> None:
        """How often a command changed sign (zeros between skipped): a position loop that hunts reverses its rail
        hundreds of times a run, each reversal a stroke of oil from the supply."""
        s = np.sign(cmd)
        s = s[s != 0]
        last = self.signs.get(name)
        if last is not None:
            s = np.r_[last, s]
        self.reversals[name] = self.reversals.get(name, 0) + int(np.sum(s[1:] != s[:-1]))
        if len(s):
            self.signs[name] = float(s[-1])

    def result(self) -> Report:
        res: Report = {}
        res.update(self.final)
        if Msg.MECH_Supply in self.have:
            if self.startup_s is not None:
                res["supply_pressure_bar"] = {
                    "min": round(self.supply[0], 3),
                    "max": round(self.supply[1], 3),
                    "startup_s": round(self.startup_s, 3),
                }
            res["reduced_pressure_bar"] = {
                f"K{k}": {
                    "min": round(self.red_min[k], 3) if self.startup_s is not None else None,
                    "max": round(self.red_max[k], 3),
                }
                for k in (1, 2)
            }
        if "stalls" in self.have and self.eng_samples >= 2:
            res["engine_stalls"] = self.stalls
        if self.reversals:
            res["rail_command_reversals"] = dict(self.reversals)
        if Msg.MECH_Clutch in self.have:
            res["cylinder_pressure_bar"] = {f"K{k}": round(self.cylinder[k], 3) for k in (1, 2)}
        if "capacity" in self.have:
            res["capacity_tracking_rms_nm"] = {
                f"K{k}": round(float(np.sqrt(self.cap_sq[k] / self.cap_n[k])), 3) if self.cap_n[k] >= 2 else None
                for k in (1, 2)
            }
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
    acc = ValveLatency(step, dp_bar, window_s)
    acc.feed(dec, WHOLE)
    return acc.result()


class ValveLatency:
    """valve_latency fed window by window (its steps in each core, in time order, with the burst in progress
    carried over); fed the whole trace at once, it is valve_latency."""

    def __init__(self, step: float = 0.2, dp_bar: float = 0.1, window_s: float = 0.1) -> None:
        self.step, self.dp_bar, self.window_s = step, dp_bar, window_s
        self.lat: dict[int, list[float]] = {1: [], 2: []}
        self.last = {1: -np.inf, 2: -np.inf}
        self.have = False

    def feed(self, dec: Decoded, core: tuple[float, float]) -> None:
        cmd, cl = dec.get(Msg.TCU_ClutchCmd), dec.get(Msg.MECH_Clutch)
        if cmd is None or cl is None or len(cmd["t"]) < 2 or len(cl["t"]) < 2:
            return
        self.have = True
        for k in (1, 2):
            s, tc = cmd[Pair.S_CCV[k - 1]], cmd["t"]
            p, tp = cl[Pair.p_Cyl[k - 1]], cl["t"]
            ds = np.diff(s)
            steps = np.flatnonzero(np.abs(ds, out=ds) >= self.step) + 1
            del ds
            lat, last = self.lat[k], self.last[k]
            for i in steps:
                t0 = tc[i]
                if not core[0] <= t0 < core[1]:
                    continue
                if t0 - last < self.window_s:  # one event per burst of changes
                    continue
                last = t0
                j0 = np.searchsorted(tp, t0)
                if j0 >= len(tp):
                    continue
                p0 = p[j0 - 1] if j0 > 0 else p[j0]
                j1 = int(np.searchsorted(tp, t0 + self.window_s, side="right"))
                hit = np.flatnonzero(np.abs(p[j0:j1] - p0) >= self.dp_bar)
                if len(hit):
                    lat.append((tp[j0 + hit[0]] - t0) * 1000.0)
            self.last[k] = last

    def result(self) -> dict:
        if not self.have:
            return {}
        return {
            f"K{k}": (
                {
                    "median_ms": round(float(np.median(lat)), 3),
                    "max_ms": round(float(np.max(lat)), 3),
                    "events": len(lat),
                }
                if lat
                else {"events": 0}
            )
            for k, lat in self.lat.items()
        }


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
