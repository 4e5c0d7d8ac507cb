"""The statistics a real-time node process writes on exit (`--stats-json`), read back by `hil run`."""

from __future__ import annotations

import json
from pathlib import Path

from .codec import Reject
from .node import Node

E2E_KINDS = (Reject.WRONGCRC, Reject.REPEATED, Reject.WRONGSEQUENCE)


def write_stats(path: Path, role: str, node: Node, dt_us: int, kernel_drops: int | None) -> None:
    """The statistics of one real-time node process (`--stats-json`), read back by `run_on_bus`."""
    st = node.stats
    stats = {
        "role": role,
        "steps": st.steps,
        "sim_s": st.steps * dt_us / 1e6,
        "frames_rx": st.frames_rx,
        "frames_tx": st.frames_tx,
        "timeouts": st.timeouts,
        "timeout_events": st.timeout_events[:50],
        # simulated time of the last valid frame received: timeouts after it mean the peer ended, not a fault
        "last_rx_s": max(node._last_rx_us.values(), default=0) / 1e6,
        "overruns": st.overruns,
        "worst_lateness_us": st.worst_lateness_us,
        "late_events": st.late_events,
        "stalls": st.stalls,
        "stalled_wall_s": round(st.stalled_wall_s, 3),
        "sync_steps": st.sync_steps,
        "sync_lost": st.sync_lost,
        "sync_joins": st.sync_joins,
        "sync_wait_s": round(st.sync_wait_s, 3),
        "e2e_errors": sum(node.codec.rejects[k] for k in E2E_KINDS),
        "rejects": node.rejects,
        "send_errors": st.send_errors,
        "held_nan": st.held_nan,
        "plant_nonfinite": int(getattr(node.model, "nonfinite", 0)),
        "kernel_rx_drops": kernel_drops,
        "last_outputs": {k: float(v) for k, v in node.outputs.items()},
    }
    path.write_text(json.dumps(stats, indent=2))


def read_stats(path: Path) -> dict:
    """A process's statistics, or {} when it wrote none (a killed process: reported as a run failure)."""
    return json.loads(path.read_text()) if path.exists() else {}
