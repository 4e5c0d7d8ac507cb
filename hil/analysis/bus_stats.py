"""Bus statistics of a trace: message timing against the DBC cycles, bus load, E2E classification, bus-wide
pauses, and the time axis of a synchronised run."""

from __future__ import annotations

import math

import numpy as np

from dbc.names import Msg, Sig
from hil.analysis.safety import crc_ok, frames_crc_ok
from hil.can.busload import frame_bits
from hil.can.contract import Contract
from hil.can.e2e import COUNTER_MODULO, DEFAULT_MAX_DELTA, E2EStatus
from hil.traces.reader import Frames, Trace, decode_frames


def e2e_classify(
    data_id: int,
    data: np.ndarray,
    dlc: np.ndarray,
    max_delta: int = DEFAULT_MAX_DELTA,
    good: np.ndarray | None = None,
    prev: int | None = None,
) -> dict:
    """What hil.can.e2e.E2EChecker would say of each frame in turn, counted, for all frames at once: the CRC
    byte by byte over the columns; the alive counter of the frames with a good CRC against the one before
    (the first is accepted as it comes, a resynchronisation, unless `prev` gives the counter of the good frame
    before these; a bad CRC leaves the counter chain alone)."""
    n = len(dlc)
    width = data.shape[1] if data.ndim == 2 else 0
    good = crc_ok(data_id, data, dlc) if good is None else good  # (`good`: crc_ok of these frames, known)
    counter = (data[good, 1] & 0x0F).astype(np.int16) if width > 1 else np.zeros(0, np.int16)
    chain = counter if prev is None else np.r_[np.int16(prev), counter]
    delta = (chain[1:] - chain[:-1]) % COUNTER_MODULO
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
        out[spec.name] = e2e_classify(spec.e2e_data_id, fr.data, fr.dlc, good=frames_crc_ok(spec.e2e_data_id, fr))
    return out


def sync_time_axis(contract: Contract, trace: Trace, speed: float = 1.0) -> dict | None:
    """A trace of a synchronised run (it has HIL_SyncStep frames) put on the plant's time axis, in place.

    A frame belongs to the step of the last HIL_SyncStep before it (hil.runtime.sync: the participants' and the
    master's frames of step k follow HIL_SyncStep(k)), so it gets that step's time, as in the lockstep
    virtual trace. Where the steps jump (the master ran free after losing its participant) the time in
    between is interpolated over the wall clock. Returns None for a trace without sync frames.
    """
    spec = contract.messages.get(Msg.HIL_SyncStep)
    fr = trace.frames.get(spec.frame_id) if spec is not None else None
    if spec is None or fr is None or not len(fr.t):
        return None
    ok = fr.dlc == spec.length
    v = decode_frames(contract, Frames(fr.t[ok], fr.data[ok], fr.dlc[ok]), spec.frame_id)
    tw = v["t"]
    us = (v[Sig.SyncStep] * v[Sig.SyncStepSize]).astype(np.int64)  # each step's start in us
    ts = us // 1_000_000 + (us % 1_000_000) / 1e6  # the arithmetic of the trace reader on the lockstep trace
    if not len(tw):
        return None
    dt = float(np.median(v[Sig.SyncStepSize])) / 1e6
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
    return {"steps": int(np.sum(v[Sig.SyncState] == 0)), "free_running_stretches": int(jump.sum())}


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


def _may_pause(trace: Trace, min_pause_s: float) -> bool:
    """False when no bus-wide silence can be longer than `min_pause_s`: every slot of a third of that length from
    the first frame to the last holds a frame (a silence that long covers two whole slots: one even when a frame's
    slot is rounded to its neighbour's). One count over the frames, instead of merging every frame's time in order."""
    ts = [t for t in map(_finite_times, trace.frames.values()) if len(t)]
    if not ts or min_pause_s <= 0.0:
        return bool(ts)
    lo = min(float(t.min()) for t in ts)
    hi = max(float(t.max()) for t in ts)
    slot = min_pause_s / 3.0
    n = int((hi - lo) / slot) + 1
    if n > 50_000_000:  # a trace of days with a short pause limit: not worth the count, look closely
        return True
    seen = np.zeros(n, dtype=bool)
    for t in ts:
        seen[((t - lo) / slot).astype(np.int64)] = True
    return not bool(seen.all())


def remove_bus_pauses(trace: Trace, min_pause_s: float) -> dict:
    """Close every bus-wide silence longer than `min_pause_s` (shifts later frames back), in place.

    A gap in one sender's frames while others go on is a timeout; silence of every sender at once is a
    pause of the whole emulator (a stalled machine or VM, which the real-time runner's stall guard turns
    into paused simulated time) or of the recorder, and is reported as such instead of as timeouts.
    """
    if not _may_pause(trace, min_pause_s):
        return {"count": 0, "total_s": 0.0}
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
    out: dict[str, dict] = {}
    for spec in contract.messages.values():
        fr = trace.frames.get(spec.frame_id)
        if fr is None:
            out[spec.name] = {"count": 0}
            continue
        d = np.diff(_finite_times(fr))
        cyc = spec.cycle_ms / 1000.0
        ent: dict[str, object] = {
            "count": int(len(fr.t)),
            "cycle_ms": spec.cycle_ms,
            "dlc_mismatch": int(np.sum(fr.dlc != spec.length)),
        }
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
        t = _finite_times(fr)
        dlc = fr.dlc if len(t) == len(fr.t) else fr.dlc[np.isfinite(fr.t)]
        idx = np.minimum(((t - t0) / window_s).astype(int), nwin - 1)
        if len(dlc) and int(dlc.min()) == int(dlc.max()):  # one length: a count per window times its bits (exact:
            bits1 = float(table[min(max(int(dlc[0]), 0), 64)])  # whole numbers of bits sum exactly either way)
            per += np.bincount(idx, minlength=nwin) * bits1
            total_bits += bits1 * len(dlc)
            continue
        bits = table[np.clip(dlc, 0, 64)]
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
