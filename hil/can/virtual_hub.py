"""The wire of the in-process CAN bus: arbitration by ID and frame timing in simulated time.

Compiled with mypyc (setup.py); the endpoints (`hil.can.virtual_bus.VirtualBus`, a python-can `BusABC`)
stay Python classes, as mypyc cannot compile a subclass of a Python class.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from typing import TYPE_CHECKING

import can

from hil.can.busload import frame_bits

if TYPE_CHECKING:
    from hil.can.virtual_bus import VirtualBus


class VirtualCanHub:
    """The wire. `lockstep=True` is the bus of synchronised time (hil.runtime.sync): no arbitration and no
    transmission time; a frame sent in step k is delivered at the start of step k+1, in the order sent,
    stamped with the time of the step that sent it."""

    def __init__(self, bitrate: int = 500_000, channel: str = "vcan0", lockstep: bool = False) -> None:
        self.bitrate = bitrate
        self.lockstep = lockstep
        self._fifo: list[tuple[int, can.Message, VirtualBus]] = []
        self.channel = channel
        self.now_ns = 0
        self._seq = 0
        self._pending: list[tuple[int, int, int, can.Message, VirtualBus]] = []
        self._ready: list[tuple[int, int, can.Message, VirtualBus]] = []  # (ID, sequence, ...) for arbitration
        self._inflight: tuple[int, can.Message, VirtualBus] | None = None
        self._bus_free_ns = 0
        self._endpoints: list[VirtualBus] = []
        self.taps: list[Callable[[float, can.Message], None]] = []  # (end time s, frame)
        self.frames_delivered = 0

    def attach(self, endpoint: VirtualBus) -> None:
        self._endpoints.append(endpoint)

    def detach(self, endpoint: VirtualBus) -> None:
        if endpoint in self._endpoints:
            self._endpoints.remove(endpoint)

    def submit(self, msg: can.Message, sender: VirtualBus) -> None:
        if self.lockstep:
            self._fifo.append((self.now_ns, msg, sender))
            return
        self._seq += 1
        heapq.heappush(self._pending, (self.now_ns, msg.arbitration_id, self._seq, msg, sender))

    def _duration_ns(self, msg: can.Message) -> int:
        return frame_bits(msg.dlc, msg.is_extended_id) * 1_000_000_000 // self.bitrate

    def advance(self, to_ns: int) -> None:
        """Transmit and deliver every frame whose transmission ends by `to_ns`.

        `_pending` holds frames by queueing time; when the bus becomes free at `start`, every frame
        queued by then moves to `_ready`, where the lowest ID wins arbitration (then the earliest queued).
        """
        if self.lockstep:
            fifo = self._fifo
            n = 0
            while n < len(fifo) and fifo[n][0] < to_ns:
                sent_ns, msg, sender = fifo[n]
                self._deliver(msg, sender, sent_ns)
                n += 1
            del fifo[:n]
            self.now_ns = to_ns
            return
        pending, ready = self._pending, self._ready
        while True:
            if self._inflight is not None:
                end_ns, msg, sender = self._inflight
                if end_ns > to_ns:
                    break
                self._inflight = None
                self._bus_free_ns = end_ns
                self._deliver(msg, sender, end_ns)
                continue
            if ready:
                start = self._bus_free_ns  # frames in `ready` were queued before the bus came free
            elif pending:
                start = max(self._bus_free_ns, pending[0][0])
            else:
                break
            if start > to_ns:
                break
            while pending and pending[0][0] <= start:
                _, arb, seq, msg, sender = heapq.heappop(pending)
                heapq.heappush(ready, (arb, seq, msg, sender))
            _, _, msg, sender = heapq.heappop(ready)
            self._inflight = (start + self._duration_ns(msg), msg, sender)
        self.now_ns = to_ns

    def _deliver(self, msg: can.Message, sender: VirtualBus, end_ns: int) -> None:
        self.frames_delivered += 1
        ts = end_ns / 1e9
        for ep in self._endpoints:
            if ep is sender and not ep.receive_own_messages:
                continue
            ep._queue.append(
                can.Message(
                    timestamp=ts,
                    arbitration_id=msg.arbitration_id,
                    is_extended_id=msg.is_extended_id,
                    is_remote_frame=msg.is_remote_frame,
                    is_error_frame=msg.is_error_frame,
                    dlc=msg.dlc,
                    data=msg.data,
                    channel=self.channel,
                    is_rx=ep is not sender,
                    check=False,
                )
            )
        for tap in self.taps:
            tap(ts, msg)
