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
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hil.can.contract import Contract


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


def _read_bytes(path: Path) -> bytes:
    if path.suffix == ".gz":
        with gzip.open(path, "rb") as f:
            return f.read()
    return path.read_bytes()


def parse_line(line: str):
    """One line -> ("frame", ts, id, data) | ("remote",) | ("error",) | ("skip",) | ("bad", kind)."""
    if not line.strip() or line.startswith("#"):
        return ("skip",)
    try:
        if line[0] == "(":
            close = line.index(")")
            ts = float(line[1:close])
            parts = line[close + 1 :].split()
            if len(parts) < 2:
                return ("bad", "truncated")
            frame = parts[1]
            ident, sep, body = frame.partition("#")
            if not sep:
                return ("bad", "no_separator")
            if body.startswith("#"):  # CAN FD: flags nibble then data
                body = body[2:]
            elif body.startswith("R"):
                return ("remote",)
            body = body.replace(".", "")
            if "_" in body:  # raw DLC suffix
                body = body.split("_")[0]
            can_id = int(ident, 16)
            if len(ident) == 8 and can_id & 0x20000000:
                return ("error",)
            data = bytes.fromhex(body)
        elif line.startswith(" ") and "[" in line:  # candump screen format
            _chan, ident, rest = line.split(None, 2)
            dlc_txt, _, hexes = rest.partition("]")
            if "remote" in hexes:
                return ("remote",)
            ts = float("nan")
            can_id = int(ident, 16)
            data = bytes.fromhex(hexes.replace(" ", "").strip())
            if len(data) != int(dlc_txt.strip("[ ")):
                return ("bad", "dlc_mismatch")
        else:
            return ("bad", "unknown_format")
    except ValueError:
        return ("bad", "bad_number")
    if len(data) > 64:
        return ("bad", "too_long")
    return ("frame", ts, can_id, data)


def read_candump(path: str | Path, max_examples: int = 5) -> Trace:
    """Read a candump log: the common form vectorised (hil.traces.fast_candump), the rest line by line."""
    from hil.traces.fast_candump import parse

    path = Path(path)
    if not path.is_file():
        raise TraceError(f"trace not found: {path}")
    try:
        buf = _read_bytes(path)
    except (OSError, EOFError) as exc:
        raise TraceError(f"cannot read {path}: {exc}") from None
    line_no, t, ids, data, dlc, others = parse(buf)
    bad: Counter = Counter()
    examples: list[tuple[int, str]] = []
    remote = errors = 0
    slow: list[tuple[int, float, int, bytes]] = []
    if len(others):
        lines = buf.decode("ascii", errors="replace").split("\n")
        for n in others.tolist():
            line = lines[n - 1]
            res = parse_line(line)
            kind = res[0]
            if kind == "frame":
                slow.append((n, res[1], res[2], res[3]))
            elif kind == "remote":
                remote += 1
            elif kind == "error":
                errors += 1
            elif kind == "bad":
                bad[res[1]] += 1
                if len(examples) < max_examples:
                    examples.append((n, f"{res[1]}: {line.strip()[:80]}"))
    n_lines = buf.count(b"\n") + (0 if buf.endswith(b"\n") or not buf else 1)
    if not len(line_no) and not slow and bad:
        raise TraceError(f"{path} is not a CAN trace (no frame in {n_lines} lines; first: {examples[0][1]})")
    width = max([8] + [len(x[3]) for x in slow])
    if slow:
        s_line = np.array([x[0] for x in slow])
        s_t = np.array([x[1] for x in slow], dtype=float)
        s_id = np.array([x[2] for x in slow], dtype=np.int64)
        s_dlc = np.array([len(x[3]) for x in slow], dtype=np.int16)
        s_data = np.frombuffer(b"".join(x[3].ljust(width, b"\0") for x in slow), np.uint8).reshape(len(slow), width)
        if width > 8:
            data = np.hstack([data, np.zeros((len(data), width - 8), np.uint8)])
        line_no = np.r_[line_no, s_line]
        t = np.r_[t, s_t]
        ids = np.r_[ids, s_id]
        dlc = np.r_[dlc, s_dlc]
        data = np.vstack([data, s_data])
    if slow:
        order = np.lexsort((line_no, ids))  # by ID, then file order
    else:
        order = np.argsort(ids, kind="stable")  # the fast path is already in file order
    ids_sorted = ids[order]
    bounds = np.flatnonzero(np.diff(ids_sorted)) + 1
    frames = {}
    for chunk in np.split(order, bounds):
        if len(chunk):
            frames[int(ids[chunk[0]])] = Frames(t[chunk], data[chunk], dlc[chunk])
    channels = _channels(buf)
    return Trace(frames, n_lines, bad, examples, remote, errors, channels)


def _channels(buf: bytes, sample: int = 2000) -> set[str]:
    """Channel names seen in the first and last lines (the trace is rarely mixed)."""
    out = set()
    lines = buf[:200_000].split(b"\n")[:sample] + buf[-200_000:].split(b"\n")[-sample:]
    for line in lines:
        parts = line.split()
        if len(parts) >= 2 and line.startswith(b"("):
            out.add(parts[1].decode("ascii", "replace"))
        elif len(parts) >= 3 and line.startswith(b" "):
            out.add(parts[0].decode("ascii", "replace"))
    return out


def _words(mat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's first 8 bytes as a little-endian and a big-endian 64-bit word."""
    m8 = np.zeros((len(mat), 8), dtype=np.uint8)
    m8[:, : min(8, mat.shape[1])] = mat[:, :8]
    le = m8.view("<u8").reshape(-1)
    be = m8.view(">u8").reshape(-1).astype(np.uint64)
    return le, be


def _extract(words: tuple[np.ndarray, np.ndarray], start: int, length: int, little: bool) -> np.ndarray:
    """Raw unsigned values of one signal for all rows at once."""
    mask = np.uint64((1 << length) - 1)
    if little:
        return (words[0] >> np.uint64(start)) & mask
    # Motorola: DBC start bit is the MSB in sawtooth numbering
    msb = (start // 8) * 8 + (7 - start % 8)  # position from the first byte's MSB
    return (words[1] >> np.uint64(64 - (msb + length))) & mask


def decode_frames(contract: Contract, frames: Frames, frame_id: int) -> dict[str, np.ndarray]:
    """Decode all frames of one message column-wise; multiplexed signals are NaN where another page is sent."""
    msg = contract.db.get_message_by_frame_id(frame_id)
    words = _words(frames.data)
    out: dict[str, np.ndarray] = {"t": frames.t}
    mux_values: dict[str, np.ndarray] = {}
    for sig in msg.signals:
        if sig.is_multiplexer:
            mux_values[sig.name] = _extract(words, sig.start, sig.length, sig.byte_order == "little_endian").astype(
                np.int64
            )
    for sig in msg.signals:
        raw = _extract(words, sig.start, sig.length, sig.byte_order == "little_endian").astype(np.int64)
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
