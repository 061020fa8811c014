"""Exporters: a store -> another dataset format (``lerobot``: LeRobot v3.0)."""
