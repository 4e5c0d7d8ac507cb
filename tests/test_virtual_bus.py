"""The in-process bus: arbitration by ID, frame timing at the bit rate, FIFO within one ID."""

from __future__ import annotations

import can

from hil.busload import frame_bits
from hil.virtual_bus import VirtualBus, VirtualCanHub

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
