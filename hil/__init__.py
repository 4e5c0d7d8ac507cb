"""CAN-bus HIL emulator for a hydromechanical dual-clutch transmission: runtime, CAN, CLI, traces."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("dct-hil")  # one place for it: pyproject.toml
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"
