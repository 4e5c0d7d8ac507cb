"""The CAN contract: loads strictly, no overlaps, round-trips, bus load, firmware C code compiles."""

import math
import random
import shutil
import subprocess

import pytest

from hil.can.busload import frame_bits, worst_case_load
from hil.can.codec import Codec, Reject

CONTROL_FRAMES = ("TCU_ClutchCmd", "MECH_Clutch")


def test_every_message_has_cycle_time_and_control_frames_are_fast(contract):
    events = {m.name for m in contract.messages.values() if m.event}
    assert events == {"HIL_SyncStep", "HIL_SyncAck", "HIL_FaultCmd"}  # the sync pair and fault commands
    for m in contract.messages.values():
        if m.event:
            continue
        assert m.cycle_ms > 0, m.name
        # what a node receives at most every 20 ms; slow emulator truth (temperatures) for analysis up to 200 ms
        assert m.cycle_ms <= (20 if m.receivers else 200), m.name
    for name in CONTROL_FRAMES:
        assert contract.messages[name].cycle_ms <= 5


def test_received_messages_have_timeouts_of_a_few_cycles(contract):
    for m in contract.messages.values():
        if m.receivers and not m.event:
            assert 2.5 * m.cycle_ms <= m.timeout_ms <= 5 * m.cycle_ms, m.name


def test_control_frames_are_e2e_protected(contract):
    for m in contract.messages.values():
        if m.receivers:  # everything one ECU consumes from another
            assert m.e2e_data_id is not None, m.name
    ids = [m.e2e_data_id for m in contract.messages.values() if m.e2e_data_id]
    assert len(ids) == len(set(ids))


def test_no_overlapping_signals(contract):
    for msg in contract.db.messages:
        pages: dict = {}
        for sig in msg.signals:
            assert sig.byte_order == "little_endian"
            mask = ((1 << sig.length) - 1) << sig.start
            assert sig.start + sig.length <= 8 * msg.length, sig.name
            for page in sig.multiplexer_ids or [None]:
                pages.setdefault(page, []).append((sig.name, mask))
        common = pages.pop(None, [])
        for group in pages.values() or [[]]:
            used = 0
            for name, mask in common + group:
                assert used & mask == 0, f"{msg.name}.{name} overlaps"
                used |= mask


def _random_values(spec, rng):
    vals = {}
    for s in spec.app_signals:
        raw_lo = math.ceil((s.minimum - s.offset) / s.scale - 1e-9)
        raw_hi = math.floor((s.maximum - s.offset) / s.scale + 1e-9)
        vals[s.name] = rng.randint(raw_lo, raw_hi) * s.scale + s.offset
    return vals


def test_every_frame_round_trips_and_matches_cantools(contract):
    rng = random.Random(7)
    tx, rx = Codec(contract), Codec(contract)
    for spec in contract.messages.values():
        if spec.message.is_multiplexed():
            continue
        for _ in range(50):
            vals = _random_values(spec, rng)
            data = tx.encode(spec.name, vals)
            assert len(data) == spec.length
            ref = spec.message.decode(data, decode_choices=False)
            got_spec, got = rx.decode(spec.frame_id, data)
            assert not isinstance(got, Reject), (spec.name, got)
            for name, v in vals.items():
                assert got[name] == pytest.approx(v, abs=1e-9)
                assert ref[name] == pytest.approx(v, abs=1e-9)
    assert sum(rx.rejects.values()) == 0


def test_fixed_slots_pack_as_the_codec_and_cantools_do(contract):
    """TxSlot (32-bit halves, no dictionary) and Codec.encode give the same bytes for every message, ties of the
    rounding included (values half a step off the grid), and cantools reads the same values back."""
    rng = random.Random(11)
    a, b = Codec(contract), Codec(contract)  # two codecs: the E2E counters advance alike
    for spec in contract.messages.values():
        slot = a.tx_slot(spec.name)
        if spec.name == "HIL_Health":
            continue
        for n in range(60):
            vals = _random_values(spec, rng)
            if n % 3 == 0:  # a tie: half a step up (clamped into the range): round-half-even decides
                vals = {s.name: min(vals[s.name] + 0.5 * s.scale, s.maximum) for s in spec.app_signals}
            slot.update(vals)  # (a random value one ulp past its maximum is clamped to it: the same raw)
            data = slot.pack()
            assert data == b.encode(spec.name, vals), spec.name
            ref = spec.message.decode(data, decode_choices=False)
            for s in spec.app_signals:
                assert ref[s.name] == pytest.approx(Codec(contract).unpack(spec.name, data)[s.name], abs=1e-9)


def test_health_frame_pages_round_trip(contract):
    codec = Codec(contract)
    data = codec.encode("HIL_Health", {"HealthPage": 2, "RejCrc": 7, "RejSequence": 3, "RejRepeated": 1})
    dec = contract.db.decode_message("HIL_Health", data, decode_choices=False)
    assert dec["RejCrc"] == 7 and dec["RejSequence"] == 3


def test_strict_encoding_refuses_out_of_range(contract):
    from hil.can.codec import EncodeError

    with pytest.raises(EncodeError):
        Codec(contract).encode("TCU_ClutchCmd", {"S_CCV1": 1.5, "S_CCV2": 0.0})
    with pytest.raises(EncodeError):
        Codec(contract).encode("TCU_ClutchCmd", {"S_CCV1": float("nan"), "S_CCV2": 0.0})


def test_frame_bits_match_linux_worst_case():
    assert frame_bits(8) == 135  # can/length.h CAN_FRAME_LEN_MAX-style figure for SFF
    assert frame_bits(0) == 55
    assert frame_bits(8, extended=True) == 160


def test_worst_case_bus_load_below_half_at_500k(contract):
    cyclic = [m for m in contract.messages.values() if not m.event]  # sync frames: only on virtual buses (README)
    load = worst_case_load(((m.length, 1000.0 / m.cycle_ms, m.is_extended) for m in cyclic), 500_000)
    assert load <= 0.50, f"{load:.1%}"


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")
def test_generated_c_source_compiles(tmp_path, contract):
    subprocess.run(
        ["cantools", "generate_c_source", str(contract.path), "-o", str(tmp_path)], check=True, capture_output=True
    )
    sources = list(tmp_path.glob("*.c"))
    assert sources
    for src in sources:
        subprocess.run(
            ["gcc", "-Wall", "-Werror", "-std=c99", "-c", str(src), "-o", str(tmp_path / "x.o")],
            check=True,
            capture_output=True,
            text=True,
        )


def test_bad_dbc_is_a_clear_error(tmp_path):
    from hil.can.contract import Contract, ContractError

    bad = tmp_path / "bad.dbc"
    bad.write_text("BO_ 1 X: 8 Y\n SG_ broken")
    with pytest.raises(ContractError):
        Contract.load(bad)
    with pytest.raises(ContractError):
        Contract.load(tmp_path / "missing.dbc")


def test_generated_enums_are_up_to_date_with_the_dbc(contract):
    """dbc/values.py and dbc/names.py are what `hil dbc values` writes from the shipped DBC (a stale file fails
    here first)."""
    from hil.tools.dbc_values import NAMES_OUTPUT, OUTPUT, render, render_names, stale

    assert OUTPUT.read_text() == render(contract.db, "dbc/dct.dbc")
    assert NAMES_OUTPUT.read_text() == render_names(contract.db, "dbc/dct.dbc")
    assert stale(contract.db, "dbc/dct.dbc") == []


def test_the_names_are_the_dbc_names(contract):
    """Msg.X and Sig.X are the DBC's names, each half's pair is (its "1" signal, its "2" signal), and every name
    of the DBC has its constant: a signal the code names but the DBC lacks is an AttributeError at import and a
    mypy error, not a KeyError in the analysis."""
    from dbc.names import MESSAGE_SIGNALS, Msg, Pair, Sig

    assert {m.name for m in contract.db.messages} == {v for k, v in vars(Msg).items() if not k.startswith("_")}
    signals = {s.name for m in contract.db.messages for s in m.signals}
    assert signals == {v for k, v in vars(Sig).items() if not k.startswith("_")}
    assert all(getattr(Sig, name) == name for name in signals)
    assert Pair.T_C_Cap == (Sig.T_C1_Cap, Sig.T_C2_Cap) and Pair.n_Shaft == ("n_Shaft1", "n_Shaft2")
    assert Pair.GearEngaged == ("GearEngaged1", "GearEngaged2") and Pair.E_Slip == ("E_Slip1", "E_Slip2")
    assert MESSAGE_SIGNALS == {m.name: tuple(s.name for s in m.signals) for m in contract.db.messages}


def test_a_renamed_signal_stops_start_up_with_one_line(tmp_path):
    """A DBC whose message lost a signal the code names (a rename) is refused when it is loaded, naming both."""
    from hil.can.contract import Contract, ContractError

    text = Contract.load().path.read_text()
    assert text.count(" T_C1_Cap ") == 1
    dbc = tmp_path / "renamed.dbc"
    dbc.write_text(text.replace(" T_C1_Cap ", " T_C1_Capacity "))
    with pytest.raises(ContractError, match=r"message HIL_Truth has no signal T_C1_Cap \(dbc/names.py names it\)"):
        Contract.load(dbc)


def test_the_enums_are_the_dbc_tables(contract):
    from dbc.values import SIGNAL_ENUMS, FaultFlag, Gear, ShiftPhase

    assert Gear.G7 == 7 and Gear.R == 8 and ShiftPhase.FINISH == 5 and FaultFlag.SYNC_LOST == 16
    tables = {s.name: dict(s.choices) for m in contract.db.messages for s in m.signals if s.choices}
    assert set(tables) == set(SIGNAL_ENUMS)  # every value table has its enum, and no enum lacks a table
    for sig, (cls, values) in SIGNAL_ENUMS.items():
        assert {v: str(n) for v, n in tables[sig].items()} == {v: cls(v).name for v in values}


def test_a_changed_value_table_stops_start_up_with_one_line(tmp_path):
    from hil.can.contract import Contract, ContractError

    text = Contract.load().path.read_text().replace('5 "FINISH"', '5 "DONE"')
    dbc = tmp_path / "changed.dbc"
    dbc.write_text(text)
    with pytest.raises(ContractError, match=r"value table of ShiftPhase differs from dbc/values.py ShiftPhase"):
        Contract.load(dbc)


def test_the_health_frame_names_timed_out_messages_by_the_fault_flag_table(contract):
    """FaultFlags bits come from the DBC's table: the plant sets each TCU message's bit while it is timed out."""
    from hil.can.virtual_bus import VirtualBus, VirtualCanHub
    from hil.runtime.node import _TIMEOUT_FLAGS

    assert [name for _, name in _TIMEOUT_FLAGS] == ["TCU_ClutchCmd", "TCU_GearCmd", "TCU_EngineReq", "TCU_ValveCfg"]
    from hil.runtime.wiring import build_plant, plant_node

    hub = VirtualCanHub()
    with VirtualBus(hub) as bus, VirtualBus(hub) as listener:
        node = plant_node(contract, bus, build_plant("idle")[0])
        flags = None
        for k in range(400):  # no TCU: every TCU message times out
            hub.advance(k * 1_000_000)
            node.tick(k)
            while (msg := listener.recv(0)) is not None:
                if msg.arbitration_id == contract.messages["HIL_Health"].frame_id:
                    vals = contract.messages["HIL_Health"].message.decode(msg.data, decode_choices=False)
                    if vals["HealthPage"] == 1:
                        flags = int(vals["FaultFlags"])
        assert flags == 0b1111


def test_the_dbc_parse_is_kept_by_content_and_a_changed_file_is_parsed_again(tmp_path, monkeypatch):
    """Contract.load keeps cantools' parse in the cache (a parse is ~10 ms of every command): read back without
    parsing, the same contract; another DBC text is a miss; an unusable cache directory only costs the parse."""
    import cantools

    from hil.can.contract import DEFAULT_DBC, Contract, ContractError, cache_dir

    monkeypatch.setenv("HIL_CACHE_DIR", str(tmp_path / "cache"))
    assert cache_dir() == tmp_path / "cache"
    fresh = Contract.load()
    assert len(list((tmp_path / "cache").glob("dbc-*.pickle"))) == 1
    parse = cantools.database.load_file

    def no_parse(*args, **kwargs):
        raise AssertionError("parsed although cached")

    monkeypatch.setattr(cantools.database, "load_file", no_parse)
    cached = Contract.load()
    assert {m.name: (m.frame_id, m.cycle_ms, [s.name for s in m.app_signals]) for m in cached.messages.values()} == {
        m.name: (m.frame_id, m.cycle_ms, [s.name for s in m.app_signals]) for m in fresh.messages.values()
    }
    changed = tmp_path / "changed.dbc"
    changed.write_text(DEFAULT_DBC.read_text() + "\n")
    with pytest.raises(ContractError, match="parsed although cached"):  # another text: not served from the cache
        Contract.load(changed)
    monkeypatch.setattr(cantools.database, "load_file", parse)
    (tmp_path / "ro").write_text("a file where the cache directory would be")
    monkeypatch.setenv("HIL_CACHE_DIR", str(tmp_path / "ro"))
    assert Contract.load(changed).messages.keys() == fresh.messages.keys()
