"""CAN-bus HIL emulator for a hydromechanical dual-clutch transmission: runtime, CAN, CLI, traces."""

__version__ = "0.1.0"
