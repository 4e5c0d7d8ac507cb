"""User errors end with one line, a hint and exit code 2; no traceback."""

import subprocess
import sys

import pytest


def hil(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-P", "-m", "hil.cli", *args], capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.parametrize(
    "args, needle",
    [
        (["run", "nosuchscenario", "--bus", "virtual"], "scenario not found"),
        (["run", "--bus", "virtual", "--dbc", "/nonexistent.dbc"], "DBC file not found"),
        (["run", "--bus", "bogus:chan"], "unknown interface"),
        (["analyze", "/nonexistent.log"], "trace not found"),
        (["plant", "--interface", "socketcan", "--channel", "vcan77", "--duration", "0.01"], "does not exist"),
    ],
)
def test_user_errors_are_one_line(args, needle):
    r = hil(*args)
    assert r.returncode == 2, r.stderr
    assert needle in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) <= 2


def test_bad_scenario_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("duration_s = -1\n[driver]\naccelerator = [[0, 0]]\n")
    r = hil("run", str(bad), "--bus", "virtual")
    assert r.returncode == 2 and "positive" in r.stderr


def test_plant_help_documents_params_and_scenarios():
    r = hil("plant", "--help")
    assert r.returncode == 0
    assert "detailed" in r.stdout and "ideal" in r.stdout and "upshift" in r.stdout
    assert "--interface" in r.stdout and "--speed" in r.stdout


@pytest.mark.parametrize("sig, code", [("SIGTERM", 143), ("SIGINT", 130)])
def test_signal_leaves_complete_trace_and_report(tmp_path, sig, code):
    import json
    import signal
    import time

    out = tmp_path / "run"
    # the NEDC (1180 s simulated, ~45 s of wall time compiled): the signal lands mid-run however slowly this
    # test's own process is scheduled (the 42 s up-shift, ~2 s of wall time, once ended before it on a busy host)
    p = subprocess.Popen(
        [sys.executable, "-P", "-m", "hil.cli", "run", "nedc", "--bus", "virtual", "--out", str(out), "--no-plots"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # a test run started in the background of a non-interactive shell inherits SIGINT ignored, and Python
        # then installs no KeyboardInterrupt handler: give the child the default disposition, as a terminal does
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    trace = out / "trace.log"
    deadline = time.time() + 60
    while time.time() < deadline and (not trace.exists() or trace.stat().st_size < 200_000):
        time.sleep(0.2)
    p.send_signal(getattr(signal, sig))
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert "Traceback" not in err
    text = trace.read_text()
    assert text.endswith("\n")
    last = text.splitlines()[-1]
    assert last.startswith("(") and "#" in last
    rep = json.loads((out / "report.json").read_text())
    assert rep["interrupted"] in ("Terminated", "KeyboardInterrupt")
    assert rep["frames"] == len(text.splitlines())


def test_version_is_the_installed_distributions():
    from importlib.metadata import version

    r = hil("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"hil {version('dct-hil')}", r.stdout + r.stderr
