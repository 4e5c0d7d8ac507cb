"""The mypyc-compiled models (setup.py) against their own Python sources.

`pip install .` compiles the plant, the TCU and the node path with mypyc; the sources stay the
reference. These tests check that the installed build is compiled where CI expects it, and that the
compiled closed loop gives the same numbers as the sources interpreted.
"""

from __future__ import annotations

import importlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hil.tools.bench import COMPILED_PACKAGES, is_compiled

ROOT = Path(__file__).resolve().parents[1]
COMPILED = [
    p.removesuffix(".py").replace("/", ".")
    for p in re.findall(r'"(\w+(?:/\w+)+\.py)"', (ROOT / "setup.py").read_text())
]

# 1.5 s of the up-shift run in virtual time: start-up, launch on K1, prefill of K2
SCRIPT = """
import json, sys
sys.path.insert(0, sys.argv[1]) if len(sys.argv) > 1 else None
from hil.tools.bench import upshift_closed_loop
import plant.model
with upshift_closed_loop() as (hub, p, t):
    rows = []
    for k in range(1500):
        hub.advance(k * 1_000_000)
        p.tick(k)
        t.tick(k)
        if k % 50 == 49:
            rows.append({**p.outputs, **t.outputs})
print(json.dumps({"file": plant.model.__file__, "rows": rows, "frames": hub.frames_delivered}))
"""


def _is_compiled(module: str) -> bool:
    return not importlib.import_module(module).__file__.endswith(".py")


def test_setup_lists_the_models():
    assert "plant.model" in COMPILED and "tcu_stub.tcu" in COMPILED and "hil.runtime.node" in COMPILED


def _could_compile() -> str | None:
    """Why `pip install .` could not have compiled the models here (None: it could, so it must have)."""
    import sysconfig

    if os.environ.get("HIL_PURE_PYTHON"):
        return "HIL_PURE_PYTHON is set"
    if shutil.which("gcc") is None and shutil.which("cc") is None:
        return "no C compiler"
    if not (Path(sysconfig.get_paths()["include"]) / "Python.h").is_file():
        return "no Python headers"
    import plant

    if Path(plant.__file__).resolve().is_relative_to(ROOT):
        return "the sources are imported (an editable install, or run without python -P)"
    return None


def test_installed_models_are_compiled():
    """Where a compiler and the headers exist, an installed package without compiled models is a broken build
    (setup.py falls back to pure Python with a warning): fail, instead of skipping unless told."""
    why = _could_compile()
    if why is not None and os.environ.get("HIL_EXPECT_COMPILED") != "1":
        pytest.skip(f"could not be compiled: {why}")
    assert [m for m in COMPILED if not _is_compiled(m)] == []
    from hil.traces import C_CANDUMP

    assert C_CANDUMP is not None  # the trace reader's C fast path (setup.py: CANDUMP)


@pytest.mark.skipif(not is_compiled(), reason="installed as pure Python (editable or no compiler)")
def test_compiled_closed_loop_matches_the_python_sources(tmp_path):
    src = tmp_path / "src"
    for pkg in COMPILED_PACKAGES:  # the repository's sources, not the installed copies
        shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("*.so", "__pycache__"))
    run = lambda *args: json.loads(  # noqa: E731
        subprocess.run([sys.executable, "-P", "-c", SCRIPT, *args], capture_output=True, text=True, check=True).stdout
    )
    compiled, source = run(), run(str(src))
    assert compiled["file"].endswith(".so") and source["file"].endswith(".py")
    assert compiled["frames"] == source["frames"] > 2000
    # Same IEEE double operations in the same order: equal up to rounding (no FMA on generic x86-64)
    for a, b in zip(compiled["rows"], source["rows"], strict=True):
        assert a.keys() == b.keys()
        for key in a:
            assert a[key] == pytest.approx(b[key], rel=1e-9, abs=1e-12), key
