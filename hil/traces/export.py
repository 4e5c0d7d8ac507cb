"""Export decoded signals: CSV (long format), Parquet (pyarrow) and MDF4 (asammdf, opens in CANape/INCA).

`dec` is what `decode_trace` returns: per message {'t': times, signal: values}.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

from hil.traces.reader import Decoded, TraceError


def _long(dec: Decoded):
    for msg, cols in sorted(dec.items()):
        t = cols["t"]
        for name, vals in cols.items():
            if name == "t":
                continue
            ok = np.isfinite(vals)
            yield msg, name, t[ok], vals[ok]


def to_csv(dec: Decoded, path: Path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "message", "signal", "value"])
        for msg, name, t, v in _long(dec):
            for ti, vi in zip(t.tolist(), v.tolist()):
                w.writerow([f"{ti:.6f}", msg, name, f"{vi:.9g}"])


def to_parquet(dec: Decoded, path: Path) -> None:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise TraceError("Parquet export needs pyarrow: pip install 'dct-hil[export]'") from None
    parts = list(_long(dec))
    n = [len(t) for *_, t, _v in parts]
    table = pa.table(
        {
            "t_s": pa.array(np.concatenate([p[2] for p in parts]) if parts else np.zeros(0)),
            "message": pa.DictionaryArray.from_arrays(
                np.repeat(np.arange(len(parts)), n).astype(np.int32), [p[0] for p in parts]
            ),
            "signal": pa.DictionaryArray.from_arrays(
                np.repeat(np.arange(len(parts)), n).astype(np.int32), [p[1] for p in parts]
            ),
            "value": pa.array(np.concatenate([p[3] for p in parts]) if parts else np.zeros(0)),
        }
    )
    pq.write_table(table, path)


def to_mdf4(dec: Decoded, path: Path) -> None:
    try:
        if "asammdf" in sys.modules and sys.modules["asammdf"] is None:
            del sys.modules["asammdf"]  # hidden from python-can at CLI start-up (hil/cli.py)
        from asammdf import MDF, Signal
    except ImportError:
        raise TraceError("MDF4 export needs asammdf: pip install 'dct-hil[export]'") from None
    mdf = MDF(version="4.10")
    for msg, cols in sorted(dec.items()):
        t = cols["t"]
        sigs = []
        for name, vals in cols.items():
            if name == "t":
                continue
            ok = np.isfinite(vals)
            if ok.sum() < 1:
                continue
            sigs.append(
                Signal(samples=vals[ok].astype(np.float64), timestamps=t[ok].astype(np.float64), name=name, comment=msg)
            )
        # one channel group per signal keeps multiplexed pages (own time bases) exact
        for s in sigs:
            mdf.append([s], acq_name=msg, comment=msg)
    mdf.save(path, overwrite=True)


def export(dec: Decoded, path: str | Path) -> str:
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        to_csv(dec, path)
    elif suffix in (".parquet", ".pq"):
        to_parquet(dec, path)
    elif suffix in (".mf4", ".mdf"):
        to_mdf4(dec, path)
    else:
        raise TraceError(f"unknown export format '{suffix}': use .csv, .parquet or .mf4")
    return str(path)
