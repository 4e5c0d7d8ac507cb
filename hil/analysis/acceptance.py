"""Acceptance: pass or fail of a run from its plant-side figures (the shift judge's rows, the run KPIs, the bus
statistics) against the scenario's criteria, plus what every run must show (hil.analysis.safety)."""

from __future__ import annotations

from hil.analysis.report import Acceptance, Report
from hil.analysis.safety import failures as safety_failures


def _stall_note(report: Report) -> str:
    """What broke the timing margin in a run of two processes: the first timeout, each process's worst lateness
    and its stalls (from their statistics), so that a failure on a loaded host names its cause."""
    parts = []
    for role, st in (("plant", report.get("plant_stats") or {}), ("tcu", report.get("tcu_stats") or {})):
        if not st:
            continue
        first = st.get("timeout_events") or []
        head = f"{role}: worst lateness {st.get('worst_lateness_us', 0) / 1000:.1f} ms, stalls {st.get('stalls', 0)}"
        if first:
            head += f", first timeout {first[0][1]} at {first[0][0]:.3f} s"
        parts.append(head)
    return f" ({'; '.join(parts)})" if parts else ""


def acceptance(report: Report, criteria: dict, judge_shifts: bool = True) -> Acceptance:
    """Pass/fail of a run from its plant-side figures: the scenario's [acceptance] criteria, plus what every run
    must show (no failed safety criterion, E2E error, timeout, non-finite plant output, missing statistics or
    unconfirmed claim). `judge_shifts` False: a shift that did not complete is no failure by itself (a run with a
    fault, judged by its safety)."""
    fails: list[str] = []
    shifts_ = report.get("shifts", [])
    for s in shifts_:
        name = f"{s['from_gear']}->{s['to_gear']} at {s['t_request_s']:.3f} s"
        outcome = s.get("outcome", "completed" if s["completed"] else "not completed")
        if judge_shifts and outcome == "not completed":
            fails.append(f"shift {name} not completed: {s.get('failure')}")
        elif judge_shifts and outcome == "cancelled" and not s["clean_return"]:
            fails.append(f"shift {name} cancelled ({s['cancel_reason']}): {s['after_cancel']}")
        for f in s.get("findings", []):
            fails.append(f"shift {name}: the controller {f}")
    want = criteria.get("shifts")
    if want is not None:
        got = [f"{s['from_gear']}-{s['to_gear']}" for s in shifts_ if s["completed"]]
        if got != list(want):
            fails.append(f"completed shifts {got}, wanted {list(want)}")
    done = [s for s in shifts_ if s["completed"]]
    for key, field, worse in (
        ("max_shift_s", "duration_s", lambda v, lim: v > lim),
        ("max_prefill_s", "prefill_s", lambda v, lim: v > lim),
        ("min_torque_ratio", "min_output_torque_ratio", lambda v, lim: v < lim),
        ("max_jerk_mps3", "peak_jerk_mps3", lambda v, lim: v > lim),
    ):
        if key not in criteria:
            continue
        for s in done:
            v = s.get(field)
            if v is None and key != "min_torque_ratio":  # (a coast shift has no torque ratio)
                fails.append(f"shift {s['from_gear']}->{s['to_gear']}: no {field}")
            elif v is not None and worse(v, criteria[key]):
                fails.append(f"shift {s['from_gear']}->{s['to_gear']}: {field} {v} against {criteria[key]}")
    if "final_gear" in criteria and report.get("final_gear") != str(criteria["final_gear"]):
        fails.append(f"final gear {report.get('final_gear')} (the plant's), wanted {criteria['final_gear']}")
    for key, count in (
        ("e2e_errors", report.get("e2e_errors")),
        ("timeouts", report.get("timeouts")),
        ("plant_nonfinite", report.get("plant_nonfinite")),
        ("held_nan", report.get("held_nan")),
    ):
        if count:
            fails.append(f"{key}: {count}" + (_stall_note(report) if key == "timeouts" else ""))
    fails.extend(report.get("run_failures", []))
    fails.extend(safety_failures(report.get("safety", {})))
    return {"passed": not fails, "failures": fails}
