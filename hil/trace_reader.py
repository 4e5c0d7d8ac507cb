"""Reading candump traces into per-ID numpy arrays, and decoding them column-wise with the DBC.

Accepted line forms (candump -l and the screen format):
    (1700000000.123456) vcan0 123#DEADBEEF
    (1700000000.123456) vcan0 12345678#R
    (0.002000) vcan0 110#3A01A00F2800C012 R
      vcan0  123   [4]  DE AD BE EF
Malformed lines are counted by kind with their first line numbers; they never abort the read.
"""

from __future__ import annotations

import gzip
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .contract import Contract


class TraceError(Exception):
    """The file is missing or is not a CAN trace at all."""


@dataclass
class Frames:
    """Frames of one arbitration ID: times (s) and a (n, 8) byte matrix with the DLC per frame."""

    t: np.ndarray
    data: np.ndarray
    dlc: np.ndarray


@dataclass
class Trace:
    frames: dict[int, Frames]
    lines: int
    bad: Counter = field(default_factory=Counter)
    bad_examples: list[tuple[int, str]] = field(default_factory=list)
    remote: int = 0
    error_frames: int = 0
    channels: set[str] = field(default_factory=set)

    @property
    def n_frames(self) -> int:
        return sum(len(f.t) for f in self.frames.values())


def _open(path: Path):
    if path.suffix == ".gz":
        return gzip.open(path, "rt", encoding="ascii", errors="replace")
    return open(path, encoding="ascii", errors="replace")


def read_candump(path: str | Path, max_examples: int = 5) -> Trace:
    path = Path(path)
    if not path.is_file():
        raise TraceError(f"trace not found: {path}")
    times: dict[int, list[float]] = defaultdict(list)
    payloads: dict[int, list[bytes]] = defaultdict(list)
    bad: Counter = Counter()
    examples: list[tuple[int, str]] = []
    remote = errors = 0
    channels: set[str] = set()
    n = 0

    def reject(kind: str, lineno: int, line: str) -> None:
        bad[kind] += 1
        if len(examples) < max_examples:
            examples.append((lineno, f"{kind}: {line.strip()[:80]}"))

    with _open(path) as f:
        for n, line in enumerate(f, start=1):
            if not line.strip() or line.startswith("#"):
                continue
            try:
                if line[0] == "(":
                    close = line.index(")")
                    ts = float(line[1:close])
                    parts = line[close + 1 :].split()
                    if len(parts) < 2:
                        reject("truncated", n, line)
                        continue
                    chan, frame = parts[0], parts[1]
                    ident, sep, body = frame.partition("#")
                    if not sep:
                        reject("no_separator", n, line)
                        continue
                    if body.startswith("#"):  # CAN FD: flags nibble then data
                        body = body[2:]
                    elif body.startswith("R"):
                        remote += 1
                        continue
                    body = body.replace(".", "")
                    if "_" in body:  # raw DLC suffix
                        body = body.split("_")[0]
                    can_id = int(ident, 16)
                    if len(ident) == 8 and can_id & 0x20000000:
                        errors += 1
                        continue
                    data = bytes.fromhex(body)
                elif line.startswith(" ") and "[" in line:  # candump screen format
                    chan, ident, rest = line.split(None, 2)
                    dlc_txt, _, hexes = rest.partition("]")
                    if "remote" in hexes:
                        remote += 1
                        continue
                    ts = float("nan")
                    can_id = int(ident, 16)
                    data = bytes.fromhex(hexes.replace(" ", "").strip())
                    if len(data) != int(dlc_txt.strip("[ ")):
                        reject("dlc_mismatch", n, line)
                        continue
                else:
                    reject("unknown_format", n, line)
                    continue
            except ValueError:
                reject("bad_number", n, line)
                continue
            if len(data) > 64:
                reject("too_long", n, line)
                continue
            channels.add(chan)
            times[can_id].append(ts)
            payloads[can_id].append(data)
    if n > 0 and not times and bad:
        raise TraceError(
            f"{path} is not a CAN trace (no frame in {n} lines; first: {examples[0][1] if examples else ''})"
        )
    frames = {}
    for can_id, ts_list in times.items():
        plist = payloads[can_id]
        width = max(8, max(len(p) for p in plist))
        dlc = np.fromiter((len(p) for p in plist), dtype=np.int16, count=len(plist))
        buf = b"".join(p.ljust(width, b"\0") for p in plist)
        mat = np.frombuffer(buf, dtype=np.uint8).reshape(len(plist), width)
        frames[can_id] = Frames(np.asarray(ts_list, dtype=float), mat, dlc)
    return Trace(frames, n, bad, examples, remote, errors, channels)


def _extract(mat: np.ndarray, start: int, length: int, little: bool) -> np.ndarray:
    """Raw unsigned values of one signal for all rows at once."""
    width = mat.shape[1]
    if little:
        word = np.zeros(len(mat), dtype=np.uint64)
        for i in range(min(width, 8)):
            word |= mat[:, i].astype(np.uint64) << np.uint64(8 * i)
        return (word >> np.uint64(start)) & np.uint64((1 << length) - 1)
    # Motorola: DBC start bit is the MSB in sawtooth numbering
    word = np.zeros(len(mat), dtype=np.uint64)
    for i in range(min(width, 8)):
        word = (word << np.uint64(8)) | mat[:, i].astype(np.uint64)
    msb = (start // 8) * 8 + (7 - start % 8)  # position from the first byte's MSB
    shift = 64 - (msb + length)
    return (word >> np.uint64(shift)) & np.uint64((1 << length) - 1)


def decode_frames(contract: Contract, frames: Frames, frame_id: int) -> dict[str, np.ndarray]:
    """Decode all frames of one message column-wise; multiplexed signals are NaN where another page is sent."""
    msg = contract.db.get_message_by_frame_id(frame_id)
    mat = frames.data
    out: dict[str, np.ndarray] = {"t": frames.t}
    mux_values: dict[str, np.ndarray] = {}
    for sig in msg.signals:
        if sig.is_multiplexer:
            mux_values[sig.name] = _extract(mat, sig.start, sig.length, sig.byte_order == "little_endian").astype(
                np.int64
            )
    for sig in msg.signals:
        raw = _extract(mat, sig.start, sig.length, sig.byte_order == "little_endian").astype(np.int64)
        if sig.is_signed:
            raw = np.where(raw >= (1 << (sig.length - 1)), raw - (1 << sig.length), raw)
        val = raw * float(sig.scale) + float(sig.offset)
        if sig.multiplexer_ids:
            sel = mux_values[sig.multiplexer_signal]
            val = np.where(np.isin(sel, sig.multiplexer_ids), val, np.nan)
        out[sig.name] = val
    return out


def decode_trace(contract: Contract, trace: Trace) -> dict[str, dict[str, np.ndarray]]:
    """Per message name: {'t': times, signal: values}. Frames with the wrong length are left out."""
    result = {}
    for frame_id, frames in trace.frames.items():
        try:
            msg = contract.db.get_message_by_frame_id(frame_id)
        except KeyError:
            continue
        ok = frames.dlc == msg.length
        if not ok.all():
            frames = Frames(frames.t[ok], frames.data[ok], frames.dlc[ok])
        result[msg.name] = decode_frames(contract, frames, frame_id)
    return result
