"""The topics of a mission recording and of the live view (docs/recording.md), and their frames.

Standard Foxglove schemas (protobuf) where one fits, so Foxglove draws them with no plug-in;
JSON with a JSON schema for the runtime's own records, which ``usv-replay`` reads back.
"""

from __future__ import annotations

MISSION_FRAME = "mission"
"""The mission's local ENU frame (x east, y north, metres, around the mission's origin)."""
BOAT_FRAME = "boat"
"""The own ship's body frame, REP-103 (x forward, y to port): the radar scan's frame too."""

FIX = "/boat/fix"                      # foxglove.LocationFix: the boat's WGS-84 position each tick
POSE = "/tf"                           # foxglove.FrameTransform mission → boat each tick
SCAN = "/radar/scan"                   # foxglove.LaserScan in the boat frame, each scan a tick used
RADAR_IMAGE = "/avoid/radar_image"     # foxglove.RawImage mono8: what the avoidance policy saw
SCENE = "/mission/scene"               # foxglove.SceneUpdate: buoys, orbits, home, the locked avoidance reference
TRACKS_SCENE = "/radar/tracks/scene"   # foxglove.SceneUpdate: the radar target tracks with CPA and TCPA
LOG = "/usv/log"                       # foxglove.Log: every event the runtime printed
STATUS = "/usv/status"                 # JSON: the tick record of docs/interfaces.md, plus "throttle"
TRACKS = "/radar/tracks"               # JSON: the tracks message of docs/interfaces.md
MISSION = "/usv/mission"               # JSON: the mission start record (origin, home, buoys, orbit radii)
SUMMARY = "/usv/summary"               # JSON: the last record of the log (summary, exit code, counters)
WORLD_OBSTACLES = "/world/obstacles"   # foxglove.SceneUpdate: the simulated vessels' true positions
WORLD_TRUTH = "/world/truth"           # JSON: the simulated vessels' true positions, one message per sample
WORLD_RECORD = "/world/record"         # JSON: the world simulator's closest approaches (surface to own-ship centre)

RUNTIME_TOPICS = (FIX, POSE, SCAN, RADAR_IMAGE, SCENE, TRACKS_SCENE, LOG, STATUS, TRACKS, MISSION, SUMMARY)
"""Written by every recording (the radar image only while the avoidance policy steers)."""
WORLD_TOPICS = (WORLD_OBSTACLES, WORLD_TRUTH, WORLD_RECORD)
"""Written by the embedded simulator's recording: the truth live, each sample as the world
simulator publishes it, and the closest approaches from the world's record at the end."""

_NUMBER = {"type": ["number", "null"]}
_STRING = {"type": ["string", "null"]}
STATUS_SCHEMA = {
    "type": "object", "title": "usv.Status",
    "properties": {"t": _NUMBER, "x": _NUMBER, "y": _NUMBER, "heading": _NUMBER, "phase": _STRING,
                   "module": _STRING, "outcome": _STRING, "stop_reason": _STRING,
                   "buoy_index": {"type": ["integer", "null"]}, "theta_total": _NUMBER, "rudder": _NUMBER,
                   "throttle": _NUMBER, "keep_out": _STRING, "steering_pwm": _NUMBER, "throttle_pwm": _NUMBER,
                   "obstacle": {"type": ["boolean", "null"]}, "min_range": _NUMBER, "avoid_track": _STRING},
}
TRACKS_SCHEMA = {"type": "object", "title": "usv.Tracks",
                 "properties": {"t": _NUMBER, "scan_stamp": _NUMBER, "frame": _STRING, "tracks": {"type": "array"}}}
RECORD_SCHEMA = {"type": "object", "title": "usv.Record"}
