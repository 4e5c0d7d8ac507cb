"""End-to-end protection in the style of AUTOSAR E2E profile 1 for classic CAN.

Layout used by every protected frame in dbc/dct.dbc: byte 0 is the CRC, the low
nibble of byte 1 is the 4-bit alive counter. The CRC-8 SAE J1850 (poly 0x1D,
init 0xFF, final xor 0xFF) covers the 16-bit data id (low byte, then high byte)
followed by the payload bytes 1..n-1.
"""

from __future__ import annotations

import enum
from typing import Final

CRC_POLY = 0x1D
CRC_INIT: Final = 0xFF
CRC_XOR: Final = 0xFF
COUNTER_MODULO = 16
#: Largest accepted counter jump (1 = strictly consecutive); larger jumps are WRONGSEQUENCE.
DEFAULT_MAX_DELTA = 2


def _make_table() -> bytes:
    table = bytearray(256)
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table[byte] = crc
    return bytes(table)


CRC_TABLE = _make_table()  # the 256 entries, for vectorised checking (hil.analysis.bus_stats.e2e_classify)
# per frame: a list (compiled code indexes it natively; bytes are indexed through a generic call), Final (a static,
# not a module-dict lookup)
_TABLE: Final[list[int]] = list(CRC_TABLE)


def crc8_sae_j1850(data: bytes | bytearray, crc: int = CRC_INIT, final_xor: bool = True) -> int:
    """CRC-8 SAE J1850; crc8_sae_j1850(b"123456789") == 0x4B."""
    table = _TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ CRC_XOR if final_xor else crc


def e2e_crc(data_id: int, payload: bytes | bytearray) -> int:
    """CRC over data id (low, high byte) and the payload without its CRC byte (bytes 1..)."""
    table = _TABLE
    crc = table[CRC_INIT ^ (data_id & 0xFF)]
    crc = table[crc ^ ((data_id >> 8) & 0xFF)]
    for i in range(1, len(payload)):
        crc = table[crc ^ payload[i]]
    return crc ^ CRC_XOR


def protect(data_id: int, payload: bytearray, counter: int) -> bytearray:
    """Write counter into byte 1 (low nibble) and the CRC into byte 0, in place."""
    payload[1] = (payload[1] & 0xF0) | (counter & 0x0F)
    payload[0] = e2e_crc(data_id, payload)
    return payload


class E2EStatus(enum.Enum):
    OK = "OK"
    REPEATED = "REPEATED"
    WRONGSEQUENCE = "WRONGSEQUENCE"
    WRONGCRC = "WRONGCRC"
    NONEWDATA = "NONEWDATA"


class E2EChecker:
    """Receiver side of one protected message: classifies each frame.

    The first frame after start or after a timeout is accepted with any counter
    (AUTOSAR's re-synchronisation); after that a counter jump of 0 is REPEATED,
    1..max_delta is OK and anything larger is WRONGSEQUENCE (frames were lost).
    """

    __slots__ = ("data_id", "max_delta", "last_counter")

    def __init__(self, data_id: int, max_delta: int = DEFAULT_MAX_DELTA) -> None:
        self.data_id = data_id
        self.max_delta = max_delta
        self.last_counter: int | None = None

    def resync(self) -> None:
        self.last_counter = None

    def check(self, payload: bytes | bytearray) -> E2EStatus:
        if len(payload) < 2 or e2e_crc(self.data_id, payload) != payload[0]:
            return E2EStatus.WRONGCRC
        counter = payload[1] & 0x0F
        last = self.last_counter
        self.last_counter = counter
        if last is None:
            return E2EStatus.OK
        delta = (counter - last) % COUNTER_MODULO
        if delta == 0:
            return E2EStatus.REPEATED
        if delta > self.max_delta:
            return E2EStatus.WRONGSEQUENCE
        return E2EStatus.OK
