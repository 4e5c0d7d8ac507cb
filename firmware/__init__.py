"""C sources of the firmware side of the contract, compiled at first use by hil/tools/firmware_build.py:
`e2e/` the E2E module (the same as hil/can/e2e.py), `tcu/` the C reference TCU (COM layer, control, calibration),
`hal/` its vECU HAL (hil_vecu.h) on SocketCAN and in-process (the C ABI of vecu_abi.h)."""
