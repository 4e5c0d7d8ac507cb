"""C sources of the firmware side of the contract (compiled at first use by hil/tools/firmware_build.py):
`e2e/` is the E2E module a C TCU uses on every frame it sends and receives, the same as hil/can/e2e.py."""
