"""Brake HIL bench: plant emulator, bench runner, CAN and MCAP infrastructure."""

__version__ = "0.1.0"
