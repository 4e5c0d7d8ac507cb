"""The in-process bus: arbitration by ID, frame timing at the bit rate, FIFO within one ID."""

from __future__ import annotations

import can

from hil.can.busload import frame_bits
from hil.can.virtual_bus import VirtualBus, VirtualCanHub

BITRATE = 500_000


def _ns(dlc: int) -> int:
    return frame_bits(dlc, False) * 1_000_000_000 // BITRATE


def _frame(arb: int, data: bytes = b"\x00" * 8) -> can.Message:
    return can.Message(arbitration_id=arb, data=data, is_extended_id=False)


def _received(bus: VirtualBus) -> list[can.Message]:
    out = []
    while (msg := bus.recv(0.0)) is not None:
        out.append(msg)
    return out


def test_lowest_id_wins_among_frames_queued_together():
    hub = VirtualCanHub(BITRATE)
    with VirtualBus(hub) as a, VirtualBus(hub) as b, VirtualBus(hub) as rx:
        a.send(_frame(0x200))
        b.send(_frame(0x100))
        hub.advance(10_000_000)
        got = _received(rx)
    assert [m.arbitration_id for m in got] == [0x100, 0x200]
    assert got[0].timestamp * 1e9 == _ns(8) and got[1].timestamp * 1e9 == 2 * _ns(8)


def test_frames_queued_during_a_transmission_compete_when_the_bus_is_free():
    hub = VirtualCanHub(BITRATE)
    with VirtualBus(hub) as a, VirtualBus(hub) as b, VirtualBus(hub) as rx:
        a.send(_frame(0x300))  # 8 bytes: on the wire for ~270 us
        hub.advance(0)  # 0x300 starts at once: the bus was idle
        hub.advance(100_000)
        a.send(_frame(0x250, b"\x02\x02"))
        hub.advance(150_000)
        b.send(_frame(0x120, b"\x03\x03\x03"))
        hub.advance(5_000_000)
        got = _received(rx)
    assert [m.arbitration_id for m in got] == [0x300, 0x120, 0x250]
    ends = [round(m.timestamp * 1e9) for m in got]
    assert _ns(8) > 150_000  # both were queued before 0x300 ended
    assert ends == [_ns(8), _ns(8) + _ns(3), _ns(8) + _ns(3) + _ns(2)]


def test_one_id_is_delivered_in_the_order_sent_and_not_before_its_end():
    hub = VirtualCanHub(BITRATE)
    with VirtualBus(hub) as a, VirtualBus(hub) as rx:
        for i in range(3):
            a.send(_frame(0x100, bytes([i])))
        hub.advance(_ns(1) - 1)
        assert _received(rx) == []  # still on the wire
        hub.advance(10_000_000)
        assert [bytes(m.data) for m in _received(rx)] == [b"\x00", b"\x01", b"\x02"]
        assert _received(a) == []  # no echo of own frames by default


def test_node_clips_out_of_range_outputs_and_counts_held_nans(contract):
    """A model's value outside its signal's range is sent at the range limit and counted; a NaN is not sent
    (the last value is held) and counted as a failure of the run (report: held_nan)."""
    from hil.can.contract import TCU_ECUS
    from hil.can.virtual_bus import VirtualBus, VirtualCanHub
    from hil.runtime.node import Node

    class Wild:
        def step(self, t, inputs, stale):
            return {"S_CCV1": 2.5, "S_CCV2": float("nan") if t > 0 else -0.5}

    hub = VirtualCanHub()
    with VirtualBus(hub) as tx, VirtualBus(hub) as rx:
        node = Node("tcu", contract, TCU_ECUS, Wild(), tx, 1000)
        for k in range(4):
            hub.advance(k * 1_000_000)
            node.tick(k)
        hub.advance(10_000_000)
        frames = [m for m in iter(lambda: rx.recv(0.0), None) if m.arbitration_id == 0x100]
    vals = [contract.db.decode_message(0x100, m.data) for m in frames]
    assert [v["S_CCV1"] for v in vals] == [1.0, 1.0]  # clipped to the DBC maximum, every 2 ms frame
    assert [v["S_CCV2"] for v in vals] == [-0.5, -0.5]  # the NaN at 2 ms: the last valid value held
    assert node.stats.clamped == 2 and node.stats.held_nan == 1
