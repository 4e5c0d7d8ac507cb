"""Benchmark: reading and decoding a 1,000,000-frame candump trace of the project's own frames.

(a) baseline: python-can's CanutilsLogReader and cantools' decode_message for every frame;
(b) hil analyze's reader (vectorised) and column-wise decoding. Both run in the same invocation, each
in a fresh subprocess so that peak memory (max RSS) is measured separately.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from hil.can.contract import Contract


def make_trace(path: Path, n_frames: int = 1_000_000) -> Path:
    from hil.can.codec import Codec

    contract = Contract.load()
    codec = Codec(contract)
    specs = [m for m in contract.messages.values() if m.fast]
    samples = {}
    for m in specs:  # a handful of distinct payloads per message, counters advancing
        vals = {s.name: min(max(0.0, s.minimum), s.maximum) for s in m.app_signals}
        samples[m.frame_id] = [codec.encode(m.name, vals).hex().upper() for _ in range(16)]
    ids = [m.frame_id for m in specs]
    with open(path, "w") as f:
        for k in range(n_frames):
            fid = ids[k % len(ids)]
            f.write(f"({1700000000 + k * 0.0004:.6f}) vcan0 {fid:03X}#{samples[fid][(k // len(ids)) % 16]}\n")
    return path


def _baseline(path: str) -> dict:
    import can
    import cantools

    db = cantools.database.load_file(str(Contract.load().path))
    t0 = time.perf_counter()
    n = 0
    for msg in can.CanutilsLogReader(path):
        db.decode_message(msg.arbitration_id, msg.data)
        n += 1
    return {"frames": n, "seconds": time.perf_counter() - t0}


def _ours(path: str) -> dict:
    from hil.traces.reader import decode_trace, read_candump

    contract = Contract.load()
    t0 = time.perf_counter()
    tr = read_candump(path)
    dec = decode_trace(contract, tr)
    n = sum(len(v["t"]) for v in dec.values())
    return {"frames": n, "seconds": time.perf_counter() - t0}


def _child(which: str, path: str) -> None:
    import resource

    res = _baseline(path) if which == "baseline" else _ours(path)
    res["max_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(res))


def run(n_frames: int = 1_000_000, workdir: Path = Path("out/bench")) -> dict:
    workdir.mkdir(parents=True, exist_ok=True)
    path = workdir / f"trace_{n_frames}.log"
    if not path.exists():
        make_trace(path, n_frames)
    out = {}
    for which in ("baseline", "ours"):
        r = subprocess.run(
            [sys.executable, "-P", "-m", "hil.tools.bench_analyze", which, str(path)],
            capture_output=True,
            text=True,
            check=True,
        )
        out[which] = json.loads(r.stdout.strip().splitlines()[-1])
    out["speedup"] = round(out["baseline"]["seconds"] / out["ours"]["seconds"], 1)
    out["trace"] = str(path)
    return out


if __name__ == "__main__":
    _child(sys.argv[1], sys.argv[2])
