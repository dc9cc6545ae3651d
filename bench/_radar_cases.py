"""Inputs for the radar benchmarks: a batched ray-casting case and a scan sequence (§3.3.1, §3.3.3)."""

from __future__ import annotations

import math

import numpy as np

from runtime.constants import BUOY_RADIUS_M, OBSTACLE_RADIUS_M
from sitl.radar import beam_angles, cast_radar


def make_radar_case(n_vessels: int = 256, n_objects: int = 5, seed: int = 0):
    """``(position_xy (N,2), heading_rad (N,), centers_xy (N,M,2), radii_m (N,M))`` for
    :func:`sitl.radar.cast_radar`: objects scattered within 12 m of each vessel."""
    rng = np.random.default_rng(seed)
    position = rng.uniform(-50.0, 50.0, (n_vessels, 2))
    heading = rng.uniform(-math.pi, math.pi, n_vessels)
    centers = position[:, None, :] + rng.uniform(-12.0, 12.0, (n_vessels, n_objects, 2))
    radii = rng.choice([OBSTACLE_RADIUS_M, BUOY_RADIUS_M], (n_vessels, n_objects))
    return position, heading, centers, radii


def make_scan_sequence(n_frames: int, n_beams: int = 360, seed: int = 0):
    """``(ranges (T, n_beams), beam_angles_rad (n_beams,), heading_rad (T,))`` of a boat heading
    north at 2 m/s, 10 Hz, while an obstacle vessel crosses from port to starboard ahead and a
    buoy stands still."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames) * 0.1
    position = np.stack([np.zeros_like(t), 2.0 * t], axis=1)
    heading = math.pi / 2 + 0.05 * np.sin(0.5 * t) + rng.normal(0.0, 0.01, n_frames)
    obstacle = np.stack([-8.0 + 1.5 * t, 6.0 + 2.0 * t], axis=1)
    buoy = np.broadcast_to([4.0, 3.0], obstacle.shape)
    centers = np.stack([obstacle, buoy], axis=1)
    ranges = cast_radar(position, heading, centers, [OBSTACLE_RADIUS_M, BUOY_RADIUS_M], n_beams=n_beams)
    return ranges, beam_angles(n_beams), heading
