"""The C side of the contract, run (not only compiled): the firmware's E2E module (firmware/e2e) against the same
test vectors as hil/can/e2e.py and against it on random frames, and the code `cantools generate_c_source` makes
from the DBC (generated at build time) packing and unpacking every message exactly as cantools does. Through
ctypes on a library built with gcc -std=c11 -Wall -Wextra -Werror (hil/tools/firmware_build.py)."""

from __future__ import annotations

import ctypes
import random
import shutil

import pytest

from hil.can.contract import Contract
from hil.can.e2e import E2EChecker, E2EStatus, crc8_sae_j1850, e2e_crc, protect

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")

STATUS = {0: E2EStatus.OK, 1: E2EStatus.REPEATED, 2: E2EStatus.WRONGSEQUENCE, 3: E2EStatus.WRONGCRC}


class Checker(ctypes.Structure):
    _fields_ = [("data_id", ctypes.c_uint16), ("max_delta", ctypes.c_uint8), ("last", ctypes.c_uint8),
                ("has_last", ctypes.c_uint8)]  # fmt: skip


@pytest.fixture(scope="module")
def lib():
    from hil.tools.firmware_build import build_test_library

    so = ctypes.CDLL(str(build_test_library()))
    so.e2e_crc8_sae_j1850.restype = ctypes.c_uint8
    so.e2e_crc.restype = ctypes.c_uint8
    so.e2e_crc.argtypes = [ctypes.c_uint16, ctypes.c_char_p, ctypes.c_size_t]
    so.e2e_check.restype = ctypes.c_int
    return so


def _buf(data: bytes):
    return ctypes.create_string_buffer(bytes(data), len(data))


def test_c_crc_gives_the_autosar_vectors(lib):
    for data, want in (
        (b"123456789", 0x4B),
        (bytes([0x00, 0x00, 0x00, 0x00]), 0x59),
        (bytes([0xF2, 0x01, 0x83]), 0x37),
        (bytes([0x0F, 0xAA, 0x00, 0x55]), 0x79),
        (bytes([0x00, 0xFF, 0x55, 0x11]), 0xB8),
        (bytes([0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF]), 0xCB),
        (bytes([0x92, 0x6B, 0x55]), 0x8C),
        (bytes([0xFF, 0xFF, 0xFF, 0xFF]), 0x74),
    ):
        assert lib.e2e_crc8_sae_j1850(_buf(data), len(data)) == want == crc8_sae_j1850(data)


def test_c_e2e_protects_and_checks_as_the_python_module_does(lib):
    rng = random.Random(5)
    for _ in range(500):
        data_id = rng.randrange(1 << 16)
        n = rng.randint(2, 8)
        payload = bytearray(rng.randrange(256) for _ in range(n))
        assert lib.e2e_crc(data_id, bytes(payload), n) == e2e_crc(data_id, payload)
        counter = rng.randrange(16)
        c_buf = _buf(payload)
        lib.e2e_protect(ctypes.c_uint16(data_id), c_buf, ctypes.c_size_t(n), ctypes.c_uint8(counter))
        assert c_buf.raw == bytes(protect(data_id, bytearray(payload), counter))
    # a receiver's classification of a sequence with repeats, gaps and corrupted frames
    chk_c, chk_py = Checker(), E2EChecker(0x1234, max_delta=2)
    lib.e2e_checker_init(ctypes.byref(chk_c), ctypes.c_uint16(0x1234), ctypes.c_uint8(2))
    counter = 0
    for _ in range(400):
        counter = (counter + rng.choice((0, 1, 1, 1, 2, 3, 7))) % 16
        frame = protect(0x1234, bytearray([0, 0, rng.randrange(256), 0x55]), counter)
        if rng.random() < 0.1:
            frame[2] ^= 0x10
        got = STATUS[lib.e2e_check(ctypes.byref(chk_c), _buf(frame), ctypes.c_size_t(len(frame)))]
        assert got is chk_py.check(bytes(frame))


def _random_raw(sig, rng: random.Random) -> int:
    lo, hi = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) if sig.is_signed else (0, (1 << sig.length) - 1)
    return rng.randint(lo, hi)


def test_generated_c_packs_and_unpacks_every_message_as_cantools(lib):
    contract = Contract.load()
    rng = random.Random(11)
    raw_t = ctypes.c_int64 * 64
    for m in contract.db.messages:
        pages = [None]
        if m.is_multiplexed():
            pages = sorted({v for s in m.signals for v in (s.multiplexer_ids or [])})
        for page in pages:
            for _ in range(20):
                values = {}
                for s in m.signals:
                    if s.is_multiplexer:
                        values[s.name] = page
                    elif page is None or page in (s.multiplexer_ids or []):
                        values[s.name] = _random_raw(s, rng)
                want = m.encode(values, scaling=False, strict=False, padding=False)
                raw = raw_t(*[values.get(s.name, 0) for s in m.signals])
                out = ctypes.create_string_buffer(8)
                assert lib.harness_pack(ctypes.c_uint32(m.frame_id), raw, out) == m.length, m.name
                assert out.raw[: m.length] == bytes(want), (m.name, page)
                back = raw_t()
                assert lib.harness_unpack(ctypes.c_uint32(m.frame_id), _buf(want), ctypes.c_size_t(m.length), back) == 0
                decoded = m.decode(bytes(want), decode_choices=False, scaling=False)
                for i, s in enumerate(m.signals):
                    if s.name in decoded:
                        assert back[i] == decoded[s.name], (m.name, s.name)
