"""CAN-bus HIL emulator for a hydromechanical dual-clutch transmission: runtime, CAN, CLI, traces."""


def __getattr__(name: str) -> str:
    # __version__ when asked for (`hil --version`), not at every import: importlib.metadata reads every installed
    # distribution's metadata, 2.2 s of each process's start in the emulated VM (over 9p)
    if name != "__version__":
        raise AttributeError(f"module 'hil' has no attribute {name!r}")
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("dct-hil")  # one place for it: pyproject.toml
    except PackageNotFoundError:  # a source tree that was never installed
        return "0+unknown"
