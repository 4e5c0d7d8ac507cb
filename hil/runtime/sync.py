"""Synchronised time (`--sync`): the plant is the time master, every participant runs one step per plant step.

The protocol, on two event frames of the DBC (`HIL_SyncStep` from the master, `HIL_SyncAck` from each
participant, both E2E-protected like every frame one ECU consumes). Order on the bus for step k:

    HIL_SyncStep(RUN, k)   master: "inputs for step k are what you received before this frame"
    participant frames(k)  each participant computes step k from those inputs and sends its frames ...
    HIL_SyncAck(DONE, k)   ... then says it is done
    master frames(k)       the master sends its frames of step k only once every participant is done

so each node sees the other's frames of step k-1 at step k, whatever the machine's speed: a frame sent in
step k is received in step k+1, in the order sent. That is the in-process lockstep bus
(`VirtualCanHub(lockstep=True)`, `hil run --bus virtual --sync`), so both give the same frames, in the same
order, with the same payloads. The master computes step k while the participants compute theirs.

Joining: a participant repeats `HIL_SyncAck(JOIN)` until the first `HIL_SyncStep`; the master waits for
`--sync-peers` of them before step 0, and takes a JOIN with a new `SyncIncarnation` (a restarted process)
at any time. Losing a partner: a participant silent for `--sync-timeout` seconds of wall time is lost; the
master says so on stderr, sets bit 4 of HIL_Health.FaultFlags and runs free (real time at `--speed`) so that
its RX timeouts and fail-safe values act as they would with a free-running controller, and returns to
lockstep when a participant joins again. A participant whose master falls silent runs free the same way
(its RX timeouts raise its fault) and does not rejoin; an END step (the plant finished or was stopped)
ends it cleanly.
"""

from __future__ import annotations

import collections
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import can

from dbc.names import Msg, Sig
from dbc.values import FaultFlag, SyncAckState, SyncState
from hil.can.codec import _E2E_REJECT, Reject
from hil.can.e2e import E2EChecker, E2EStatus, e2e_crc
from hil.runtime.node import Node
from hil.runtime.runners import RealtimeOptions, Schedule, gc_paused, run_realtime

SYNC_STEP = Msg.HIL_SyncStep
SYNC_ACK = Msg.HIL_SyncAck
RUN, END = int(SyncState.RUN), int(SyncState.END)
DONE, JOIN, LEAVE = int(SyncAckState.DONE), int(SyncAckState.JOIN), int(SyncAckState.LEAVE)
SYNC_LOST_FLAG = int(FaultFlag.SYNC_LOST)
_JOIN_REPEAT_S = 0.2


class SyncError(Exception):
    """A synchronised run cannot start (no partner joined in time); the message says what to do."""


@dataclass
class SyncOptions:
    # wall seconds a partner may stay silent before it is lost. Margin: the slowest step seen in the emulated
    # VM took ~0.1 s and a host stall paused it for 0.85 s; 5 s is 6x that, and costs 5 s after a real loss
    timeout_s: float = 5.0
    join_timeout_s: float = 120.0  # for the first partner: a Python start-up in the emulated VM takes ~15 s
    peers: int = 1  # master: participants to wait for before step 0
    participant: int = 1  # participant: its number on the bus
    # poll the bus this long in each wait before blocking: where waking a blocked process is slow (the
    # emulated VM: a step took ~20 ms blocking, ~4 ms polling, as both wait for each other twice a step)
    spin_s: float = 0.0


class SyncPort(can.BusABC):
    """The node's bus under synchronised time.

    In lockstep the sync loop reads the real bus and queues the data frames here, so the node receives
    exactly the frames of the steps before; the master's frames are held until its participants are done.
    Free-running, it passes frames straight through and hands sync frames to `on_sync`.
    """

    def __init__(self, raw: can.BusABC, sync_ids: frozenset[int], on_sync: Callable[[can.Message], None]) -> None:
        self.raw = raw
        self.sync_ids = sync_ids
        self.on_sync = on_sync
        self.queue: collections.deque[can.Message] = collections.deque()
        self.held: list[can.Message] = []
        self.hold = False
        self.passthrough = False
        self.send_errors = 0
        self.channel_info = getattr(raw, "channel_info", "sync port")
        super().__init__(channel=getattr(raw, "channel", "sync"))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.hold:
            self.held.append(msg)
        else:
            self.raw.send(msg)

    def flush(self) -> None:
        for msg in self.held:
            try:
                self.raw.send(msg)
            except can.CanError:
                self.send_errors += 1
        self.held.clear()

    def is_sync(self, msg: can.Message) -> bool:
        return msg.arbitration_id in self.sync_ids and not msg.is_extended_id

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.queue:
            return self.queue.popleft()
        if not self.passthrough:
            return None
        while True:
            msg = self.raw.recv(0.0)
            if msg is None or not self.is_sync(msg):
                return msg
            self.on_sync(msg)

    def _recv_internal(self, timeout: float | None):
        return (self.queue.popleft() if self.queue else None), False

    def shutdown(self) -> None:
        super().shutdown()  # the real bus belongs to the caller


def _note(role: str, text: str) -> None:
    print(f"hil {role}: {text}", file=sys.stderr, flush=True)


class _SyncEnd:
    """Shared pieces of both ends: the sync frames' encoding and the counters in NodeStats."""

    def __init__(self, node: Node, raw: can.BusABC, dt_us: int, opts: SyncOptions) -> None:
        self.node = node
        self.raw = raw
        self.dt_us = dt_us
        self.opts = opts
        contract = node.contract
        self.step_spec = contract.messages[SYNC_STEP]
        self.ack_spec = contract.messages[SYNC_ACK]
        self.port = SyncPort(raw, frozenset({self.step_spec.frame_id, self.ack_spec.frame_id}), self._on_sync)
        node.bus = self.port

    def _on_sync(self, msg: can.Message) -> None:  # a sync frame while running free
        pass

    def _send(self, name: str, values: dict[str, float]) -> None:
        spec = self.node.contract.messages[name]
        data = self.node.codec.encode(name, values)
        try:
            self.raw.send(can.Message(arbitration_id=spec.frame_id, is_extended_id=False, data=data, check=False))
        except can.CanError:
            self.node.stats.send_errors += 1

    def _reject(self, kind: Reject) -> None:
        self.node.codec.rejects[kind] += 1

    def _recv(self, left: float, spin_until: float) -> can.Message | None:
        if time.monotonic() < spin_until:
            return self.raw.recv(0.0)
        return self.raw.recv(min(left, 0.5))


class SyncMaster(_SyncEnd):
    """The plant's end: announces each step, waits for every participant, then releases its own frames."""

    def __init__(
        self, node: Node, raw: can.BusABC, dt_us: int, opts: SyncOptions, rt: RealtimeOptions, role: str = "plant"
    ) -> None:
        super().__init__(node, raw, dt_us, opts)
        self.rt = rt
        self.role = role
        self.peers: dict[int, int] = {}  # participant -> incarnation
        self.checkers: dict[int, E2EChecker] = {}  # per participant: they share one frame ID
        self.acked: set[int] = set()
        self.joined = False  # a participant joined while running free
        self.free = False

    # -- sync frames --------------------------------------------------------
    def _on_ack(self, msg: can.Message, k: int | None) -> None:
        data = msg.data
        spec = self.ack_spec
        if len(data) != spec.length:
            return self._reject(Reject.WRONG_DLC)
        if e2e_crc(spec.e2e_data_id or 0, data) != data[0]:
            return self._reject(Reject.WRONGCRC)
        v = self.node.codec.unpack(SYNC_ACK, data)
        who, inc, state = int(v[Sig.SyncParticipant]), int(v[Sig.SyncIncarnation]), int(v[Sig.SyncAckState])
        known = self.peers.get(who) == inc
        if state == JOIN:
            if known:
                self.checkers[who].check(data)  # a repeat of a JOIN already taken: keep the counter in step
                return
            self.peers[who] = inc
            self.checkers[who] = E2EChecker(spec.e2e_data_id or 0)
            self.checkers[who].check(data)
            self.acked.add(who)  # it starts with the next step
            self.joined = True
            self.node.stats.sync_joins += 1
            _note(self.role, f"sync participant {who} joined" + (f" at step {k}" if k is not None else ""))
            return
        if not known:
            return self._reject(Reject.UNKNOWN_ID)  # an earlier incarnation, or nobody we know
        status = self.checkers[who].check(data)
        if status is not E2EStatus.OK:
            return self._reject(_E2E_REJECT[status])
        if state == LEAVE:
            del self.peers[who]
            self.acked.discard(who)
            _note(self.role, f"sync participant {who} left at step {k}")
        elif state == DONE:
            if k is not None and int(v[Sig.SyncAckStep]) == k:
                self.acked.add(who)
            else:
                self._reject(Reject.WRONGSEQUENCE)  # an answer to another step
        else:
            self._reject(Reject.OUT_OF_RANGE)

    def _on_sync(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.ack_spec.frame_id:
            self._on_ack(msg, None)
        # a HIL_SyncStep from another master on the bus is not ours to follow

    def _send_step(self, state: int, k: int) -> None:
        self._send(SYNC_STEP, {Sig.SyncState: state, Sig.SyncStep: k & 0xFFFFFFFF, Sig.SyncStepSize: self.dt_us})

    def _read_until(self, done: Callable[[], bool], deadline: float, k: int | None) -> bool:
        """Read the real bus: data frames to the node's queue, sync frames to the protocol, until done()."""
        port, ack_id = self.port, self.ack_spec.frame_id
        spin_until = time.monotonic() + self.opts.spin_s if k is not None else 0.0
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            msg = self._recv(left, spin_until)
            if msg is None:
                continue
            if port.is_sync(msg):
                if msg.arbitration_id == ack_id:
                    self._on_ack(msg, k)
            else:
                port.queue.append(msg)
        return True

    # -- the run ------------------------------------------------------------
    def await_peers(self) -> None:
        """Before step 0: wait for `opts.peers` participants to join."""
        t0 = time.monotonic()
        _note(self.role, f"sync: waiting for {self.opts.peers} participant(s) to send HIL_SyncAck JOIN")
        if not self._read_until(lambda: len(self.peers) >= self.opts.peers, t0 + self.opts.join_timeout_s, None):
            raise SyncError(
                f"no sync participant joined within {self.opts.join_timeout_s:g} s. Hint: start the controller "
                "with --sync on the same bus (`hil tcu --sync`), or run the plant without --sync"
            )
        self.port.queue.clear()  # frames before the first step are nobody's inputs (none are sent in sync mode)
        self.node.stats.sync_wait_s += time.monotonic() - t0

    def _lose(self, k: int) -> None:
        missing = sorted(set(self.peers) - self.acked)
        for who in missing:
            del self.peers[who]
        self.node.stats.sync_lost += 1
        self.node.extra_fault_flags |= SYNC_LOST_FLAG
        _note(
            self.role,
            f"sync participant(s) {missing} silent for {self.opts.timeout_s:g} s at step {k}: lost; "
            f"running free at speed {self.rt.speed:g} until one joins again",
        )

    def run(self, n_steps: int | None, on_step: Callable[[int], bool] | None = None) -> int:
        """Steps 0.. in lockstep (free-running while no participant is there); returns the steps done."""
        node, port, stats = self.node, self.port, self.node.stats
        sched: Schedule | None = None
        k = 0
        try:
            with gc_paused(not self.rt.keep_gc):
                while n_steps is None or k < n_steps:
                    if self.peers and not self.free:
                        self.acked = set()
                        self._send_step(RUN, k)
                        port.hold = True
                        node.tick(k)
                        t_wait = time.monotonic()
                        ok = self._read_until(lambda: self.acked >= self.peers.keys(), t_wait + self.opts.timeout_s, k)
                        stats.sync_wait_s += time.monotonic() - t_wait
                        port.hold = False
                        port.flush()
                        stats.sync_steps += 1
                        if not ok or not self.peers:
                            if not ok:
                                self._lose(k)
                            self.free, port.passthrough, self.joined = True, True, False
                            sched = Schedule(node, self.dt_us, self.rt, k + 1)
                    else:
                        if sched is None:
                            sched = Schedule(node, self.dt_us, self.rt, k)
                        sched.wait(k)
                        node.tick(k)
                        if self.joined and self.peers:
                            self.joined, self.free, port.passthrough, sched = False, False, False, None
                    k += 1
                    if on_step is not None and on_step(k):
                        break
        finally:
            self._send_step(END, k)
            stats.send_errors += port.send_errors
            port.shutdown()
        return k


class SyncParticipant(_SyncEnd):
    """The TCU's end: one step per HIL_SyncStep, then HIL_SyncAck DONE."""

    def __init__(self, node: Node, raw: can.BusABC, dt_us: int, opts: SyncOptions, rt: RealtimeOptions) -> None:
        super().__init__(node, raw, dt_us, opts)
        self.rt = rt
        self.incarnation = int.from_bytes(os.urandom(1), "little")
        self.step: int | None = None
        self.state = RUN

    def _ack(self, state: int, k: int) -> None:
        self._send(
            SYNC_ACK,
            {
                Sig.SyncAckState: state,
                Sig.SyncAckStep: k & 0xFFFFFFFF,
                Sig.SyncParticipant: self.opts.participant,
                Sig.SyncIncarnation: self.incarnation,
            },
        )

    def _await_step(self, deadline: float, repeat_join: bool) -> bool:
        """Read until the next HIL_SyncStep: data frames before it are this step's inputs."""
        port, step_id = self.port, self.step_spec.frame_id
        next_join = time.monotonic()
        spin_until = 0.0 if repeat_join else next_join + self.opts.spin_s
        while True:
            now = time.monotonic()
            if repeat_join and now >= next_join:
                self._ack(JOIN, 0)
                next_join = now + _JOIN_REPEAT_S
            if now >= deadline:
                return False
            msg = self._recv(min(deadline - now, _JOIN_REPEAT_S), spin_until)
            if msg is None:
                continue
            if not port.is_sync(msg):
                port.queue.append(msg)
                continue
            if msg.arbitration_id != step_id:
                continue  # another participant's answer
            data = msg.data
            if len(data) != self.step_spec.length:
                self._reject(Reject.WRONG_DLC)
                continue
            if e2e_crc(self.step_spec.e2e_data_id or 0, data) != data[0]:
                self._reject(Reject.WRONGCRC)
                continue
            # the step number is the sequence check (stronger than the 4-bit counter, which a forged frame
            # with a valid CRC would put out of step)
            v = self.node.codec.unpack(SYNC_STEP, data)
            step, state = int(v[Sig.SyncStep]), int(v[Sig.SyncState])
            if self.step is not None and (step != self.step + 1 if state == RUN else step < self.step):
                self._reject(Reject.WRONGSEQUENCE)  # not the next step: forged or from another master
                continue
            self.step, self.state = step, state
            return True

    def run(self, n_steps: int | None) -> int:
        node, stats = self.node, self.node.stats
        t0 = time.monotonic()
        if not self._await_step(t0 + self.opts.join_timeout_s, repeat_join=True):
            raise SyncError(
                f"no HIL_SyncStep from a sync master within {self.opts.join_timeout_s:g} s. Hint: start the plant "
                "with --sync on the same bus (`hil plant --sync`), or run the controller without --sync"
            )
        stats.sync_wait_s += time.monotonic() - t0
        _note("tcu", f"sync: following the master from step {self.step}")
        k = self.step or 0
        left = False
        try:
            with gc_paused(not self.rt.keep_gc):
                while self.state == RUN and (n_steps is None or k < n_steps):
                    node.tick(k)
                    self._ack(DONE, k)
                    stats.sync_steps += 1
                    t_wait = time.monotonic()
                    ok = self._await_step(t_wait + self.opts.timeout_s, repeat_join=False)
                    stats.sync_wait_s += time.monotonic() - t_wait
                    if not ok:
                        stats.sync_lost += 1
                        _note(
                            "tcu",
                            f"sync master silent for {self.opts.timeout_s:g} s after step {k}: lost; "
                            f"running free at speed {self.rt.speed:g}",
                        )
                        self.port.passthrough = True
                        left = True
                        run_realtime(node, n_steps, self.dt_us, self.rt, k0=k + 1)
                        return node.stats.steps
                    k = self.step if self.step is not None else k + 1
        finally:
            if not left and self.state == RUN:
                self._ack(LEAVE, k)
            self.port.shutdown()
        return k
