"""TCU stub: clutch control and shift strategy. Pure logic: no CAN, no clock."""
