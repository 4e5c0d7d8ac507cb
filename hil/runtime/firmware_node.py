"""A vECU shared library as a participant of the in-process bus: raw frames in and out, time from the bus step.

The library is any `.so` that exports the C ABI of firmware/hal/vecu_abi.h (ours: the C reference TCU linked with
firmware/hal/vecu_inprocess.c). Unlike a `Node`, which decodes signals for a Python model, this participant moves
frames and time only: the firmware unpacks, checks (E2E, DLC, timeouts) and packs its own frames exactly as it does
on SocketCAN. Each tick k: the frames the hub delivered go to `vecu_lib_rx` stamped k x dt, then `vecu_lib_step`
runs the tasks that fall due, then every frame the firmware sent goes on the bus. The library has static state,
as firmware does: one run at a time per loaded library (a second FirmwareNode on the same file resets it).
"""

from __future__ import annotations

import ctypes
import json
from pathlib import Path

from hil.can.virtual_bus import VirtualBus
from hil.runtime.node import NodeStats

ABI_VERSION = 1
REQUIRED = ("vecu_lib_abi", "vecu_lib_task_period_us", "vecu_lib_init", "vecu_lib_rx", "vecu_lib_step", "vecu_lib_tx")
_MAX_DLC = 8


class FirmwareError(RuntimeError):
    """A library that does not export the vECU ABI (or another version of it): one line says which."""


def load_library(path: str | Path) -> ctypes.CDLL:
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as exc:
        raise FirmwareError(f"cannot load the firmware library {path}: {exc}") from None
    missing = ", ".join(name for name in REQUIRED if not hasattr(lib, name))
    if missing:
        raise FirmwareError(f"{path} does not export the vECU ABI (firmware/hal/vecu_abi.h): missing {missing}")
    lib.vecu_lib_abi.restype = ctypes.c_uint32
    lib.vecu_lib_task_period_us.restype = ctypes.c_uint32
    lib.vecu_lib_rx.argtypes = (ctypes.c_uint64, ctypes.c_uint32, ctypes.c_char_p, ctypes.c_uint8)
    lib.vecu_lib_rx.restype = None
    lib.vecu_lib_step.argtypes = (ctypes.c_uint64,)
    lib.vecu_lib_step.restype = None
    lib.vecu_lib_tx.argtypes = (
        ctypes.POINTER(ctypes.c_uint32),
        ctypes.POINTER(ctypes.c_uint8 * _MAX_DLC),
        ctypes.POINTER(ctypes.c_uint8),
    )
    lib.vecu_lib_tx.restype = ctypes.c_int
    if hasattr(lib, "vecu_lib_stats"):
        lib.vecu_lib_stats.restype = ctypes.c_char_p
    version = lib.vecu_lib_abi()
    if version != ABI_VERSION:
        raise FirmwareError(f"{path} speaks vECU ABI {version}; this runtime speaks {ABI_VERSION}")
    return lib


class FirmwareNode:
    """The TCU role on the in-process bus, played by a vECU library (the `tick(k)` of a Node)."""

    def __init__(self, name: str, library: str | Path, bus: VirtualBus, dt_us: int = 1000) -> None:
        self.name = name
        self.path = Path(library)
        self.lib = load_library(library)
        self.bus = bus
        self.dt_us = dt_us
        period_us = int(self.lib.vecu_lib_task_period_us())
        if period_us <= 0:
            raise FirmwareError(f"{library}: task period {period_us} us")
        self.task_period_s = period_us / 1e6
        self.stats = NodeStats()
        self.skipped = 0  # extended, remote, error or FD frames: not classic frames of the contract
        self.lib.vecu_lib_init()
        direct = bus.direct()
        if direct is None:
            raise FirmwareError("the firmware participant needs the in-process bus without filters")
        self._queue, self._submit = direct
        self._id = ctypes.c_uint32()
        self._dlc = ctypes.c_uint8()
        self._data = (ctypes.c_uint8 * _MAX_DLC)()
        # made once: a ctypes call costs about a microsecond, and building its arguments as much again
        self._tx_args = (ctypes.byref(self._id), ctypes.byref(self._data), ctypes.byref(self._dlc))

    def tick(self, k: int) -> None:
        t_us = k * self.dt_us
        lib, queue, stats = self.lib, self._queue, self.stats
        rx = lib.vecu_lib_rx
        while queue:
            _, (arb, ext, data, special), _ = queue.popleft()
            stats.frames_rx += 1
            if ext or special is not None:
                self.skipped += 1
                continue
            rx(t_us, arb, data, len(data))
        lib.vecu_lib_step(t_us)
        tx, args, submit = lib.vecu_lib_tx, self._tx_args, self._submit
        ident, dlc, buf = self._id, self._dlc, self._data
        while tx(*args):
            submit((ident.value, False, bytes(buf)[: dlc.value], None))
            stats.frames_tx += 1
        stats.steps = k + 1

    def firmware_stats(self) -> dict:
        """The firmware's own counters (vecu_lib_stats), or {} where the library has none."""
        if not hasattr(self.lib, "vecu_lib_stats"):
            return {}
        text = self.lib.vecu_lib_stats()
        try:
            return json.loads(text.decode()) if text else {}
        except ValueError:
            return {"unparsed": text.decode(errors="replace")}
