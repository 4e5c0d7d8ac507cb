"""Transmission physics: hydraulics, clutch mechanics, driveline, engine, vehicle, driver. Pure: no CAN, no clock."""
