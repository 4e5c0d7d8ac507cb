"""Traces: the candump writer, the readers, the fast candump parser, export."""

import importlib
from types import ModuleType

#: the C half of the candump reader and writer (hil/traces/_candump.c, built by setup.py), or None where it was not
#: built: then hil.traces.fast_candump and hil.traces.writer use numpy
C_CANDUMP: ModuleType | None
try:
    C_CANDUMP = importlib.import_module("hil.traces._candump")
except ImportError:
    C_CANDUMP = None

#: the error-frame bit of a SocketCAN CAN ID (linux/can.h CAN_ERR_FLAG): candump writes error frames with it set
CAN_ERR_FLAG = 0x20000000
