"""Traces: the candump writer, the readers, the fast candump parser, export."""

#: the error-frame bit of a SocketCAN CAN ID (linux/can.h CAN_ERR_FLAG): candump writes error frames with it set
CAN_ERR_FLAG = 0x20000000
