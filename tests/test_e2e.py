from hil.can.e2e import E2EChecker, E2EStatus, crc8_sae_j1850, e2e_crc, protect


def test_crc8_sae_j1850_check_value():
    # AUTOSAR CRC spec: CRC-8 SAE J1850 over "123456789" is 0x4B
    assert crc8_sae_j1850(b"123456789") == 0x4B


def test_crc8_autosar_vectors():
    # AUTOSAR SWS CRC library, CRC8 (SAE J1850) test vectors
    assert crc8_sae_j1850(bytes([0x00, 0x00, 0x00, 0x00])) == 0x59
    assert crc8_sae_j1850(bytes([0xF2, 0x01, 0x83])) == 0x37
    assert crc8_sae_j1850(bytes([0x0F, 0xAA, 0x00, 0x55])) == 0x79
    assert crc8_sae_j1850(bytes([0x00, 0xFF, 0x55, 0x11])) == 0xB8
    assert crc8_sae_j1850(bytes([0x33, 0x22, 0x55, 0xAA, 0xBB, 0xCC, 0xDD, 0xEE, 0xFF])) == 0xCB
    assert crc8_sae_j1850(bytes([0x92, 0x6B, 0x55])) == 0x8C
    assert crc8_sae_j1850(bytes([0xFF, 0xFF, 0xFF, 0xFF])) == 0x74


def test_e2e_crc_covers_data_id_and_payload():
    payload = bytearray(b"\x00\x03\x11\x22\x33")
    assert e2e_crc(0x1100, payload) == crc8_sae_j1850(bytes([0x00, 0x11]) + bytes(payload[1:]))
    assert e2e_crc(0x1100, payload) != e2e_crc(0x1101, payload)


def _frames(n, data_id=0x1234):
    return [bytes(protect(data_id, bytearray([0, 0, i, 0x55]), i & 0xF)) for i in range(n)]


def test_checker_classifies_ok_repeated_skipped_corrupted():
    f = _frames(8)
    chk = E2EChecker(0x1234, max_delta=2)
    assert chk.check(f[0]) is E2EStatus.OK
    assert chk.check(f[1]) is E2EStatus.OK
    assert chk.check(f[1]) is E2EStatus.REPEATED
    assert chk.check(f[3]) is E2EStatus.OK  # one lost frame is within the window
    assert chk.check(f[7]) is E2EStatus.WRONGSEQUENCE
    bad = bytearray(f[0])
    bad[2] ^= 0x01
    assert chk.check(bytes(bad)) is E2EStatus.WRONGCRC
    assert E2EChecker(0x9999).check(f[0]) is E2EStatus.WRONGCRC  # wrong data id


def test_counter_wraps():
    chk = E2EChecker(0x1234)
    statuses = [chk.check(fr) for fr in _frames(40)]
    assert all(s is E2EStatus.OK for s in statuses)


def test_vectorised_classification_counts_as_the_checker_does():
    """hil analyze classifies all frames of a message at once (bus_stats.e2e_classify); on frames with bad CRCs,
    repeats, lost frames, short and over-long payloads it counts exactly what E2EChecker says frame by frame."""
    import random

    import numpy as np

    from hil.analysis.bus_stats import e2e_classify
    from hil.can.e2e import E2EChecker, protect

    rng = random.Random(9)
    data_id, rows, dlcs = 0x1A5, [], []
    counter = 0
    for _ in range(4000):
        n = rng.choice([8] * 12 + [0, 1, 2, 5])
        payload = protect(data_id, bytearray(rng.randrange(256) for _ in range(max(n, 2))), counter)[:n]
        r = rng.random()
        if r < 0.05 and n:
            payload[0] ^= 0x40  # corrupted
        counter = (counter + (0 if r < 0.1 else rng.choice([1, 1, 1, 2, 3, 7]))) % 16
        rows.append(bytes(payload).ljust(8, b"\0"))
        dlcs.append(n)
    chk = E2EChecker(data_id)
    want: dict = {}
    for row, n in zip(rows, dlcs):
        status = chk.check(row[:n]).value
        want[status] = want.get(status, 0) + 1
    data = np.frombuffer(b"".join(rows), np.uint8).reshape(-1, 8)
    got = e2e_classify(data_id, data, np.array(dlcs))
    assert {k: v for k, v in got.items() if v} == want
    assert all(want.get(k, 0) > 50 for k in ("OK", "REPEATED", "WRONGSEQUENCE", "WRONGCRC"))
