"""Build hook: compile the plant, the TCU and the node path to C extensions with mypyc (the same .py sources).

Why mypyc: the models are plain, type-annotated Python classes; mypyc turns them into native
classes with unboxed floats, 4-5x faster per step (`hil bench`: compiled_speedup), with no
second implementation to keep in step. numba would need the models rewritten as array kernels
and compiles at run time (minutes in the emulated VM); Cython would need a second dialect.
Without a C compiler, or with HIL_PURE_PYTHON=1, or for an editable install (so that edits take
effect), the package installs as pure Python and behaves the same.
"""

import os
import sys

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext

COMPILED = [
    "plant/hydraulics.py",
    "plant/clutch.py",
    "plant/driveline.py",
    "plant/engine.py",
    "plant/engine_ecu.py",
    "plant/vehicle.py",
    "plant/driver.py",
    "plant/gear_actuators.py",
    "plant/friction.py",
    "plant/thermal.py",
    "plant/gearbox_thermal.py",
    "plant/oil.py",
    "plant/faults.py",
    "plant/scenario.py",
    "plant/params.py",
    "plant/model.py",
    "tcu_stub/reading.py",
    "tcu_stub/rails.py",
    "tcu_stub/drive_state.py",
    "tcu_stub/clutch_control.py",
    "tcu_stub/shift_strategy.py",
    "tcu_stub/adaptation.py",
    "tcu_stub/diagnosis.py",
    "tcu_stub/launch.py",
    "tcu_stub/shift_sequence.py",
    "tcu_stub/limp_home.py",
    "tcu_stub/tcu.py",
    "hil/can/e2e.py",
    "hil/can/busload.py",
    "hil/can/contract.py",
    "hil/can/codec.py",
    "hil/runtime/node.py",
    "hil/traces/writer.py",
    "hil/analysis/filters.py",  # the jerk filter's recursion: a loop over samples
    "hil/can/virtual_hub.py",  # not virtual_bus.py: a subclass of python-can's BusABC stays Python
]


# one C extension per package, compiled in parallel (build_ext --parallel = cores): 23 s instead of 1 min 54 s as
# one unit on this 2-core machine, and as fast per step (`hil run upshift` 20 s: 1.60 s against 1.62 s); a call
# between the groups goes through mypyc's exported function table, within a group it is direct
GROUPS = [
    ([p for p in COMPILED if p.startswith(pkg)], pkg.rstrip("/").replace("/", "_"))
    for pkg in ("plant/", "tcu_stub/", "hil/")
]


class OptionalBuildExt(build_ext):
    """A failed compile (no gcc, no Python headers) leaves the pure-Python package, with a warning."""

    def finalize_options(self) -> None:
        super().finalize_options()
        if self.parallel is None:  # the groups' C files compile side by side
            self.parallel = os.cpu_count() or 1

    def run(self) -> None:
        try:
            super().run()
        except Exception as exc:  # noqa: BLE001 - any build failure falls back to the sources
            for ext in self.extensions:
                path = self.get_ext_fullpath(ext.name)
                if os.path.exists(path):
                    os.remove(path)
            print(f"WARNING: compiled models not built ({exc}); installing pure Python", file=sys.stderr)


# the candump reader's fast path: one pass over the text in C (hil/traces/fast_candump.py falls back to numpy)
CANDUMP = Extension(
    "hil.traces._candump",
    ["hil/traces/_candump.c"],
    extra_compile_args=["-std=c11", "-O2", "-Wall", "-Wextra", "-Werror"],
)


def ext_modules() -> list:
    if os.environ.get("HIL_PURE_PYTHON") or "editable_wheel" in sys.argv:
        return []
    try:
        from mypyc.build import mypycify
    except ImportError:
        print("WARNING: mypyc not available; installing pure Python", file=sys.stderr)
        return [CANDUMP]
    # numpy and cantools are not in the isolated build environment (on a fresh machine they are not installed yet):
    # their calls stay Python calls, and an ignore that the lint needs (where they are installed) is unused here,
    # which [tool.mypy]'s warn_unused_ignores would turn into a failed compile and a pure-Python install
    flags = ["--ignore-missing-imports", "--no-warn-unused-ignores"]
    try:
        compiled = mypycify([*flags, *COMPILED], opt_level="3", debug_level="0", separate=GROUPS)
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - a type error must not break the install
        print(f"WARNING: mypyc failed ({exc}); installing pure Python", file=sys.stderr)
        compiled = []
    return [*compiled, CANDUMP]


setup(ext_modules=ext_modules(), cmdclass={"build_ext": OptionalBuildExt})
