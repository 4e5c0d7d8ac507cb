"""Runtime: virtual bus, nodes, timeouts and fail-safe, rejections, deterministic traces."""

import can
import pytest

from hil.can.codec import Reject
from hil.can.contract import PLANT_ECUS, TCU_ECUS
from hil.can.virtual_bus import VirtualBus, VirtualCanHub
from hil.runtime.node import Node
from hil.runtime.runners import RealtimeOptions, run_realtime, run_virtual
from hil.traces.writer import CandumpWriter


class EchoTcu:
    """Small test node: commands a ramp and remembers what it received."""

    def __init__(self):
        self.seen = []

    def step(self, t, inputs, stale):
        self.seen.append((t, inputs.get("p_Cyl1"), "MECH_Clutch" in stale))
        return {"S_CCV1": min(1.0, t), "S_CCV2": -0.5}


class MirrorPlant:
    """Small test node: reports back the valve command it received as a pressure."""

    def __init__(self):
        self.cmds = []

    def step(self, t, inputs, stale):
        self.cmds.append((t, inputs["S_CCV1"], "TCU_ClutchCmd" in stale))
        return {"p_Cyl1": 10.0 * max(inputs["S_CCV1"], 0.0)}


def _pair(contract, trace_path=None, steps=200, stop_tcu_at=None):
    hub = VirtualCanHub(bitrate=contract.bitrate)
    writer = CandumpWriter(trace_path) if trace_path else None
    if writer:
        hub.taps.append(writer)
    plant, tcu = MirrorPlant(), EchoTcu()
    with VirtualBus(hub) as pb, VirtualBus(hub) as tb:
        pn = Node("plant", contract, PLANT_ECUS, plant, pb)
        tn = Node("tcu", contract, TCU_ECUS, tcu, tb)
        for k in range(steps):
            hub.advance(k * 1_000_000)
            pn.tick(k)
            if stop_tcu_at is None or k < stop_tcu_at:
                tn.tick(k)
    if writer:
        writer.close()
    return pn, tn, plant, tcu


def test_two_nodes_exchange_frames_with_bus_delay(contract):
    pn, tn, plant, tcu = _pair(contract, steps=100)
    assert pn.stats.frames_rx > 0 and tn.stats.frames_rx > 0
    # TCU_ClutchCmd every 2 ms: the plant sees the ramp with at most one cycle plus the frame time of delay
    t, cmd, stale = plant.cmds[50]
    assert not stale
    assert 0.045 <= cmd <= 0.05
    assert sum(pn.codec.rejects.values()) == 0 and sum(tn.codec.rejects.values()) == 0


def test_virtual_time_is_deterministic_byte_for_byte(contract, tmp_path):
    _pair(contract, tmp_path / "a.log", steps=300)
    _pair(contract, tmp_path / "b.log", steps=300)
    a, b = (tmp_path / "a.log").read_bytes(), (tmp_path / "b.log").read_bytes()
    assert a == b and len(a) > 1000
    first = a.splitlines()[0].decode()
    assert first.startswith("(0.000") and " vcan0 " in first and "#" in first


def test_killed_peer_gives_fail_safe_after_timeout(contract):
    pn, tn, plant, tcu = _pair(contract, steps=200, stop_tcu_at=100)
    timeout_s = contract.messages["TCU_ClutchCmd"].timeout_ms / 1000
    by_t = {round(t, 3): (c, s) for t, c, s in plant.cmds}
    assert by_t[0.099][0] > 0.09 and not by_t[0.099][1]
    # within the timeout the last valid command is held ...
    assert by_t[round(0.100 + timeout_s - 0.002, 3)][0] > 0.09
    # ... after it the documented fail-safe value (-1: drain, clutch opens) is used
    assert by_t[round(0.100 + timeout_s + 0.002, 3)] == (-1.0, True)
    assert pn.stats.timeouts >= 1
    assert pn.stats.timeout_events[0][1] in {
        "TCU_ClutchCmd",
        "TCU_GearCmd",
        "TCU_EngineReq",
        "TCU_ValveCfg",
        "TCU_Status",
    }


def test_first_frames_before_any_reception_use_fail_safe(contract):
    hub = VirtualCanHub()
    with VirtualBus(hub) as bus:
        node = Node("plant", contract, PLANT_ECUS, MirrorPlant(), bus)
        node.tick(0)
        assert node.inputs["S_CCV1"] == -1.0 and "TCU_ClutchCmd" in node.stale
        assert node.stats.timeouts == 0  # never-received is NONEWDATA, not a timeout event


def test_bad_frames_are_counted_by_kind_and_last_value_held(contract):
    hub = VirtualCanHub()
    plant = MirrorPlant()
    with VirtualBus(hub) as pb, VirtualBus(hub) as attacker:
        pn = Node("plant", contract, PLANT_ECUS, plant, pb)
        from hil.can.codec import Codec

        good = Codec(contract)
        k = 0

        def send(data, arb=0x100, ext=False, dlc=None, remote=False):
            nonlocal k
            attacker.send(
                can.Message(
                    arbitration_id=arb,
                    data=data,
                    is_extended_id=ext,
                    is_remote_frame=remote,
                    dlc=dlc if dlc is not None else len(data),
                    check=False,
                )
            )
            hub.advance(k * 1_000_000 + 900_000)
            k += 1
            pn.tick(k)

        f0 = good.encode("TCU_ClutchCmd", {"S_CCV1": 0.25, "S_CCV2": 0.0})
        send(f0)
        assert pn.inputs["S_CCV1"] == 0.25
        send(f0)  # same counter again
        bad = bytearray(good.encode("TCU_ClutchCmd", {"S_CCV1": 0.9, "S_CCV2": 0.0}))
        bad[3] ^= 0x40
        send(bytes(bad))  # corrupted
        send(good.encode("TCU_ClutchCmd", {"S_CCV1": 0.9, "S_CCV2": 0.0})[:5])  # wrong DLC
        send(b"\x01\x02", arb=0x7FF)  # unknown ID
        send(b"", remote=True, dlc=6)  # remote frame
        for _ in range(5):
            good.encode("TCU_ClutchCmd", {"S_CCV1": 0.0, "S_CCV2": 0.0})  # skip counters
        send(good.encode("TCU_ClutchCmd", {"S_CCV1": 0.8, "S_CCV2": 0.0}))  # stale counter jump
        rej = pn.codec.rejects
        assert rej[Reject.REPEATED] == 1
        assert rej[Reject.WRONGCRC] >= 1
        assert rej[Reject.WRONG_DLC] == 1
        assert rej[Reject.UNKNOWN_ID] == 1
        assert rej[Reject.REMOTE_OR_ERROR] == 1
        assert rej[Reject.WRONGSEQUENCE] == 1
        assert pn.inputs["S_CCV1"] == 0.25  # the last valid command is held


def test_run_virtual_stops_on_request(contract):
    hub = VirtualCanHub()
    with VirtualBus(hub) as b:
        node = Node("tcu", contract, TCU_ECUS, EchoTcu(), b)
        done = run_virtual([node], hub, 1000, on_step=lambda k: k == 9)
    assert done == 10 and node.stats.steps == 10


class FakeTime:
    """The clock and sleep of hil.runtime.runners, simulated: the stall tests then count exactly, on any machine."""

    def __init__(self) -> None:
        self.now_ns = 1_000_000_000

    def perf_counter_ns(self) -> int:
        return self.now_ns

    def monotonic(self) -> float:
        return self.now_ns / 1e9

    def sleep(self, seconds: float) -> None:
        self.now_ns += round(seconds * 1e9)


class _Sleeper:
    """A node whose step 10 stalls for 60 periods (a descheduled process, a paused VM)."""

    def __init__(self, clock: FakeTime, period_s: float) -> None:
        from hil.runtime.node import NodeStats

        self.stats = NodeStats()
        self.clock = clock
        self.period_s = period_s

    def tick(self, k: int) -> None:
        if k == 10:
            self.clock.sleep(60 * self.period_s)


@pytest.fixture
def fake_time(monkeypatch):
    import hil.runtime.runners

    clock = FakeTime()
    monkeypatch.setattr(hil.runtime.runners, "time", clock)
    return clock


def test_realtime_catches_up_after_a_stall_by_default(fake_time):
    log = run_realtime(_Sleeper(fake_time, 0.005), 100, 5000)
    # step 11 starts 59 periods late, step k (70 - k): steps 11..68 are more than a period late, run back to back
    assert log.overruns == 58 and log.stalls == 0


def test_realtime_re_anchors_after_a_stall_with_max_lag(fake_time):
    node = _Sleeper(fake_time, 0.005)
    log = run_realtime(node, 100, 5000, RealtimeOptions(max_lag_ms=50))
    assert log.stalls == 1 and node.stats.stalls == 1 and node.stats.stalled_wall_s == pytest.approx(0.295)
    assert log.overruns == 1  # only the step after the stall: no burst of catch-up steps


def test_cpu_lists_parse_like_taskset_and_pin_the_process():
    import os
    import subprocess
    import sys

    import pytest

    from hil.runtime.runners import parse_cpu_list

    assert parse_cpu_list("1") == (1,) and parse_cpu_list("0,2-3") == (0, 2, 3)
    for bad in ("", "3-1", "x", "-1"):
        with pytest.raises(ValueError):
            parse_cpu_list(bad)
    cpu = min(os.sched_getaffinity(0))
    code = (
        "import os; from hil.runtime.runners import RealtimeOptions, apply_realtime_options; "
        f"print(apply_realtime_options(RealtimeOptions(cpus=({cpu},))), sorted(os.sched_getaffinity(0)))"
    )
    out = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["[]", f"[{cpu}]"]
    code = code.split(";")[1].strip() + "; print(apply_realtime_options(RealtimeOptions(cpus=(4095,))))"
    out = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, check=True).stdout
    assert "CPU affinity [4095] not applied" in out


def test_kernel_drop_counter_and_receive_buffer_on_a_real_socket():
    """SO_MEMINFO and SO_RCVBUF(FORCE) are generic socket options: checked on a UDP socket (no CAN here);
    the SocketCAN suite checks them on vcan0."""
    import socket
    import types

    from hil.can.buses import enlarge_rx_buffer, kernel_rx_drops

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        rx.bind(("127.0.0.1", 0))
        rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # tiny: a burst overflows it
        bus = types.SimpleNamespace(socket=rx)
        assert kernel_rx_drops(bus) == 0
        for _ in range(500):
            tx.sendto(b"12345678", rx.getsockname())
        assert kernel_rx_drops(bus) > 0
        assert enlarge_rx_buffer(bus, 1 << 20) >= 200_000  # at least rmem_max without CAP_NET_ADMIN
    assert kernel_rx_drops(types.SimpleNamespace()) is None  # not a socket bus (virtual)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:  # python-can's UdpMulticastBus keeps it here
        udp = types.SimpleNamespace(_multicast=types.SimpleNamespace(_socket=rx))
        assert kernel_rx_drops(udp) == 0 and enlarge_rx_buffer(udp, 1 << 20) >= 200_000


def test_the_plant_declares_its_step_and_the_node_refuses_one_that_is_no_whole_number_of_its_ticks():
    """solver.step_s is the plant's integration step: a step of 2 ticks is stepped every 2 ticks (h = 2 ms per
    step, not per tick), and half a tick is refused with one line instead of integrating at the wrong rate."""
    from hil.can.contract import Contract
    from hil.can.virtual_bus import VirtualBus, VirtualCanHub
    from hil.runtime.wiring import build_plant, plant_node
    from plant.params import ParameterError

    contract = Contract.load()
    with VirtualBus(VirtualCanHub()) as bus:
        plant, _ = build_plant("idle", sets=("solver.step_s=0.002",))
        assert plant_node(contract, bus, plant, 1000).task_steps == 2
        plant, _ = build_plant("idle", sets=("solver.step_s=0.0005",))
        with pytest.raises(ParameterError, match="solver.step_s: .*not a multiple of the step 1000 us"):
            plant_node(contract, bus, plant, 1000)
