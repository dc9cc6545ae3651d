"""Simulated world: vessel dynamics, obstacles, buoys, radar, mock autopilot."""
