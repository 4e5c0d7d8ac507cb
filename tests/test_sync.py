"""Synchronised time (hil.runtime.sync): master and participant in two threads on python-can's in-process `virtual`
bus, against the lockstep in-process run; lost and joining partners; E2E on the sync frames.

Every verdict here is on frames and steps, not on wall time: the sync protocol makes the run the same on a
fast or a slow machine. Wall-clock timeouts are only for noticing a partner that is gone (stated per test).
"""

from __future__ import annotations

import itertools
import threading

import can
import pytest

from hil.can.codec import Reject
from hil.can.contract import PLANT_ECUS, TCU_ECUS, Contract
from hil.runtime.node import Node
from hil.runtime.run_spec import RunSpec
from hil.runtime.runners import RealtimeOptions
from hil.runtime.session import run_in_virtual_time
from hil.runtime.sync import JOIN, SyncError, SyncMaster, SyncOptions, SyncParticipant
from plant.model import Plant
from plant.scenario import load_scenario
from tcu_stub.tcu import Tcu

_channels = itertools.count()


def _channel() -> str:
    return f"hil-sync-test-{next(_channels)}"


class Recorder:
    """Every frame on the bus, in order, as `ID#DATA` (what candump would show, timestamps aside)."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None:
                self.frames.append(f"{msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()}")

    def close(self) -> list[str]:
        self._stop.set()
        self._thread.join()
        while (msg := self.bus.recv(0.0)) is not None:
            self.frames.append(f"{msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()}")
        self.bus.shutdown()
        return self.frames


def _plant_node(contract: Contract, bus: can.BusABC, scenario: str = "upshift") -> Node:
    sc = load_scenario(scenario)
    return Node("plant", contract, PLANT_ECUS, Plant("detailed", sc), bus, 1000, scenario_id=sc.scenario_id)


def _tcu_node(contract: Contract, bus: can.BusABC) -> Node:
    return Node("tcu", contract, TCU_ECUS, Tcu(h=0.001), bus, 1000)


def _start(target, *args) -> tuple[threading.Thread, dict]:
    box: dict = {}

    def run() -> None:
        try:
            box["result"] = target(*args)
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            box["error"] = exc

    th = threading.Thread(target=run, daemon=True)
    th.start()
    return th, box


def without_sync(frames: list[str]) -> list[str]:
    return [f for f in frames if not f.startswith(("3F0#", "3F1#"))]


def test_two_threads_in_sync_give_the_lockstep_virtual_trace(tmp_path, contract):
    steps = 1500  # launch: clutch filled and slipping, gear commands, every message's cycle several times
    channel = _channel()
    rec = Recorder(channel)
    with can.Bus(interface="virtual", channel=channel) as pbus, can.Bus(interface="virtual", channel=channel) as tbus:
        opts = SyncOptions(timeout_s=30.0, join_timeout_s=30.0)  # only a hung thread would reach these
        master = SyncMaster(_plant_node(contract, pbus), pbus, 1000, opts, RealtimeOptions())
        part = SyncParticipant(_tcu_node(contract, tbus), tbus, 1000, opts, RealtimeOptions())
        pt, pbox = _start(part.run, None)
        master.await_peers()
        master.run(steps)
        pt.join(30)
        assert not pt.is_alive() and "error" not in pbox, pbox
    got = rec.close()
    run_in_virtual_time(RunSpec("upshift", tmp_path, plots=False, duration=steps / 1000, sync=True))
    want = [line.split()[2] for line in (tmp_path / "trace.log").read_text().splitlines()]
    assert without_sync(got) == want
    # the sync frames themselves: JOINs, then per step one SyncStep and one DONE, then the END step
    sync = [f for f in got if f.startswith(("3F0#", "3F1#"))]
    assert sum(f.startswith("3F0#") for f in sync) == steps + 1
    assert master.node.stats.sync_steps == part.node.stats.sync_steps == steps
    assert master.node.stats.timeouts == part.node.stats.timeouts == 0
    assert sum(master.node.codec.rejects.values()) == 0 and sum(part.node.codec.rejects.values()) == 0


def test_lockstep_bus_changes_only_the_interleaving_not_what_each_node_sends(tmp_path):
    """Every frame sent in a step arrives before the next step on the arbitrated bus too, so the nodes behave
    the same on both: per ID, the same payloads in the same order."""
    run_in_virtual_time(RunSpec("upshift", tmp_path / "arb", plots=False, duration=6.0))
    run_in_virtual_time(RunSpec("upshift", tmp_path / "sync", plots=False, duration=6.0, sync=True))

    def per_id(path):
        out: dict[str, list[str]] = {}
        for line in (path / "trace.log").read_text().splitlines():
            ident, _, data = line.split()[2].partition("#")
            out.setdefault(ident, []).append(data)
        return out

    arb, sync = per_id(tmp_path / "arb"), per_id(tmp_path / "sync")
    from hil.can.contract import Contract

    cyclic = [m for m in Contract.load().messages.values() if not m.event]  # every cyclic frame, both nodes
    assert arb == sync and len(arb) == len(cyclic)


def test_master_loses_a_silent_participant_runs_free_and_takes_a_new_one(contract):
    """A participant that stops answering (a killed process) is lost after the sync timeout (1 s here:
    the participant thread answers within milliseconds while it runs); the master runs free, its RX timeout
    drains the clutches, and a new participant's JOIN brings it back into lockstep."""
    channel = _channel()
    with can.Bus(interface="virtual", channel=channel) as pbus, can.Bus(interface="virtual", channel=channel) as tbus:
        opts = SyncOptions(timeout_s=1.0, join_timeout_s=30.0)
        master = SyncMaster(_plant_node(contract, pbus), pbus, 1000, opts, RealtimeOptions(speed=1.0))
        part = SyncParticipant(_tcu_node(contract, tbus), tbus, 1000, opts, RealtimeOptions())
        part._ack = _silent_after(part, 500)  # answers steps 0..499, then goes silent without a LEAVE
        pt, _ = _start(part.run, 500)
        master.await_peers()
        new = {}

        def on_step(k: int) -> bool:
            if k == 1000 and "thread" not in new:  # free-running by now: a new TCU process joins
                new["bus"] = tbus2 = can.Bus(interface="virtual", channel=channel)  # opened now, as a process would
                p2 = SyncParticipant(_tcu_node(contract, tbus2), tbus2, 1000, opts, RealtimeOptions())
                new["part"] = p2
                new["thread"], new["box"] = _start(p2.run, None)
            return k >= 2500

        master.run(None, on_step)
        new["thread"].join(30)
        pt.join(30)
        new["bus"].shutdown()
    st = master.node.stats
    assert st.sync_lost == 1 and st.sync_joins == 2
    assert master.node.extra_fault_flags & 16  # HIL_Health.FaultFlags bit 4
    assert any(name == "TCU_ClutchCmd" for _, name in st.timeout_events)
    assert 0 < st.sync_steps < 2500  # lockstep before the loss and after the join, free in between
    assert new["part"].node.stats.sync_steps > 500  # the new participant followed to the END step
    assert "error" not in new["box"], new["box"]


def _silent_after(part: SyncParticipant, n: int):
    """Wrap a participant's answers so that it stops answering after step n-1, as a killed process would."""
    send = part._ack

    def ack(state: int, k: int) -> None:
        if state == JOIN or k < n:
            send(state, k)

    return ack


def test_no_participant_is_a_clear_error(contract):
    channel = _channel()
    with can.Bus(interface="virtual", channel=channel) as pbus:
        master = SyncMaster(_plant_node(contract, pbus), pbus, 1000, SyncOptions(join_timeout_s=0.2), RealtimeOptions())
        with pytest.raises(SyncError, match="no sync participant joined within 0.2 s"):
            master.await_peers()
    with can.Bus(interface="virtual", channel=_channel()) as tbus:
        part = SyncParticipant(
            _tcu_node(contract, tbus), tbus, 1000, SyncOptions(join_timeout_s=0.2), RealtimeOptions()
        )
        with pytest.raises(SyncError, match="no HIL_SyncStep from a sync master"):
            part.run(None)


def test_forged_sync_frames_are_rejected_and_counted(contract):
    """A SyncAck with a wrong CRC, and a SyncStep that is not the next step, change nothing and are counted."""
    channel = _channel()
    with (
        can.Bus(interface="virtual", channel=channel) as pbus,
        can.Bus(interface="virtual", channel=channel) as tbus,
        can.Bus(interface="virtual", channel=channel) as evil,
    ):
        opts = SyncOptions(timeout_s=30.0, join_timeout_s=30.0)
        master = SyncMaster(_plant_node(contract, pbus, "idle"), pbus, 1000, opts, RealtimeOptions())
        part = SyncParticipant(_tcu_node(contract, tbus), tbus, 1000, opts, RealtimeOptions())
        pt, _ = _start(part.run, None)
        master.await_peers()
        forger = Contract.load()
        from hil.can.codec import Codec

        codec = Codec(forger)

        def on_step(k: int) -> bool:
            if k == 100:
                evil.send(can.Message(arbitration_id=0x3F1, is_extended_id=False, data=bytes(8)))
                step = codec.encode("HIL_SyncStep", {"SyncState": 0, "SyncStep": 5000, "SyncStepSize": 1000})
                evil.send(can.Message(arbitration_id=0x3F0, is_extended_id=False, data=step))
            return k >= 400

        master.run(None, on_step)
        pt.join(30)
    assert master.node.codec.rejects[Reject.WRONGCRC] == 1
    assert part.node.codec.rejects[Reject.WRONGSEQUENCE] == 1  # not step k+1: refused
    assert master.node.stats.sync_steps == part.node.stats.sync_steps == 400
    assert master.node.stats.timeouts == 0


class _Peer:
    """A participant's HIL_SyncAck frames, written by hand (its own alive counter), for the master's protocol."""

    def __init__(self, who: int, incarnation: int) -> None:
        from hil.can.codec import Codec

        self.codec = Codec(Contract.load())
        self.who, self.inc = who, incarnation

    def ack(self, state: int, step: int = 0) -> can.Message:
        values = {"SyncAckState": state, "SyncAckStep": step, "SyncParticipant": self.who, "SyncIncarnation": self.inc}
        return can.Message(arbitration_id=0x3F1, is_extended_id=False, data=self.codec.encode("HIL_SyncAck", values))


def _master(contract) -> tuple[SyncMaster, can.BusABC]:
    bus = can.Bus(interface="virtual", channel=_channel())
    return SyncMaster(_plant_node(contract, bus, "idle"), bus, 1000, SyncOptions(peers=2), RealtimeOptions()), bus


def _all_done(m: SyncMaster) -> bool:
    return m.acked >= m.peers.keys()


def test_sync_edge_cases_join_repeat_leave_stale_incarnation_wrong_step_two_participants(contract):
    from dbc.values import SyncAckState

    done, join, leave = int(SyncAckState.DONE), int(SyncAckState.JOIN), int(SyncAckState.LEAVE)
    m, bus = _master(contract)
    a, b = _Peer(1, 7), _Peer(2, 9)
    m._on_ack(a.ack(join), None)
    m._on_ack(a.ack(join), None)  # a repeated JOIN of the same incarnation: taken once
    assert m.peers == {1: 7} and m.node.stats.sync_joins == 1
    m._on_ack(b.ack(join), None)
    assert m.peers == {1: 7, 2: 9} and m.node.stats.sync_joins == 2  # two participants
    # step 5: the master waits for both; one DONE is not enough, a DONE for another step does not count
    m.acked = set()
    m._on_ack(a.ack(done, 5), 5)
    assert not _all_done(m)
    m._on_ack(b.ack(done, 4), 5)
    assert not _all_done(m) and m.node.codec.rejects[Reject.WRONGSEQUENCE] == 1
    m._on_ack(b.ack(done, 5), 5)
    assert _all_done(m)
    # participant 1 restarts (a new incarnation): its JOIN replaces the old one, whose answers are then refused
    a2 = _Peer(1, 8)
    m._on_ack(a2.ack(join), 6)
    assert m.peers[1] == 8 and m.node.stats.sync_joins == 3
    m.acked = set()
    m._on_ack(a.ack(done, 7), 7)
    assert m.node.codec.rejects[Reject.UNKNOWN_ID] == 1 and 1 not in m.acked
    # LEAVE: participant 2 is no longer waited for
    m._on_ack(b.ack(leave, 7), 7)
    assert m.peers == {1: 8}
    m._on_ack(a2.ack(done, 7), 7)
    assert _all_done(m)
    m.port.shutdown()
    bus.shutdown()
