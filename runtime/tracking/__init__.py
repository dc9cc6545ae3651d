"""Radar target tracking (ARPA for the LaserScan): detections, Kalman tracks, CPA and TCPA.

Pure and socket-free: :func:`detect` turns one scan into objects, :class:`Tracker` follows
them from scan to scan, :func:`closest_point_of_approach` is the one CPA/TCPA rule.
Interfaces: docs/interfaces.md ("Radar target tracks"); behaviour: docs/runtime.md.
"""

from runtime.tracking.cpa import closest_point_of_approach, range_rate_mps
from runtime.tracking.detections import Detection, detect
from runtime.tracking.tracker import BUOY, COASTING, CONFIRMED, TENTATIVE, TargetTrack, Tracker, TrackerConfig

__all__ = ["BUOY", "COASTING", "CONFIRMED", "TENTATIVE", "Detection", "TargetTrack", "Tracker", "TrackerConfig",
           "closest_point_of_approach", "detect", "range_rate_mps"]
