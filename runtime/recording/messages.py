"""The runtime's records as standard Foxglove messages (``foxglove.messages``): the boat's fix
and pose, the radar scan and image, the mission scene, the radar target tracks, the log.

Pure functions of plain values; the recorder's writer thread calls them, never the tick."""

from __future__ import annotations

import math

import numpy as np
from foxglove import messages as fm

from runtime import constants as C
from runtime import conventions as cv
from runtime.recording.topics import BOAT_FRAME, MISSION_FRAME

BUOY_RGBA = (0.0, 0.6, 0.0, 1.0)
ORBIT_RGBA = (0.0, 0.6, 0.0, 0.6)
HOME_RGBA = (0.1, 0.1, 0.1, 1.0)
REFERENCE_RGBA = (0.85, 0.15, 0.15, 0.9)
TRACK_RGBA = (0.9, 0.5, 0.0, 0.8)
TRUTH_RGBA = (0.25, 0.25, 0.25, 0.9)
ORBIT_POINTS = 72
WARNING_WORDS = ("lost", "stop", "refus", "fault", "giving up", "could not", "cannot", "warning")


def stamp(unix_s: float) -> fm.Timestamp:
    return fm.Timestamp.from_epoch_secs(unix_s)


def _colour(rgba) -> fm.Color:
    return fm.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _pose(x_m: float, y_m: float, heading_rad: float = 0.0, z_m: float = 0.0) -> fm.Pose:
    qx, qy, qz, qw = cv.heading_to_quaternion(heading_rad)
    return fm.Pose(position=fm.Vector3(x=x_m, y=y_m, z=z_m), orientation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw))


def location_fix(unix_s: float, lat: float, lon: float) -> fm.LocationFix:
    """The boat's WGS-84 fix, degrees."""
    return fm.LocationFix(timestamp=stamp(unix_s), frame_id=BOAT_FRAME, latitude=float(lat), longitude=float(lon),
                          altitude=0.0)


def boat_transform(unix_s: float, x_m: float, y_m: float, heading_rad: float) -> fm.FrameTransform:
    """The boat frame in the mission frame: translation (x, y), rotation ψ about +z."""
    qx, qy, qz, qw = cv.heading_to_quaternion(heading_rad)
    return fm.FrameTransform(timestamp=stamp(unix_s), parent_frame_id=MISSION_FRAME, child_frame_id=BOAT_FRAME,
                             translation=fm.Vector3(x=x_m, y=y_m, z=0.0),
                             rotation=fm.Quaternion(x=qx, y=qy, z=qz, w=qw))


def laser_scan(unix_s: float, scan) -> fm.LaserScan:
    """A decoded scan (:class:`runtime.laserscan.Scan`) in the boat frame; beams at equal angles
    from the first to the last."""
    angles = np.asarray(scan.angles_rad, float)
    msg = fm.LaserScan(timestamp=stamp(unix_s), frame_id=BOAT_FRAME, pose=_pose(0.0, 0.0),
                       start_angle=float(angles[0]), end_angle=float(angles[-1]),
                       ranges=np.asarray(scan.ranges_m, float).tolist())
    if scan.intensities is not None:
        msg.intensities = np.asarray(scan.intensities, float).tolist()
    return msg


def radar_image(unix_s: float, image: np.ndarray) -> fm.RawImage:
    """The avoidance policy's uint8 radar image (θ_ref up) as mono8."""
    img = np.ascontiguousarray(np.asarray(image, np.uint8).reshape(image.shape[-2:]))
    return fm.RawImage(timestamp=stamp(unix_s), frame_id="avoid_reference", width=img.shape[1], height=img.shape[0],
                       encoding="mono8", step=img.shape[1], data=img.tobytes())


def _entity(unix_s: float, entity_id: str, **primitives) -> fm.SceneEntity:
    return fm.SceneEntity(timestamp=stamp(unix_s), frame_id=MISSION_FRAME, id=entity_id, **primitives)


def _label(x_m: float, y_m: float, text: str, rgba) -> fm.TextPrimitive:
    return fm.TextPrimitive(pose=_pose(x_m, y_m, z_m=1.0), billboard=True, font_size=14.0, scale_invariant=True,
                            color=_colour(rgba), text=text)


def _disc(x_m: float, y_m: float, radius_m: float, rgba, height_m: float = 0.5) -> fm.CylinderPrimitive:
    return fm.CylinderPrimitive(pose=_pose(x_m, y_m, z_m=0.5 * height_m),
                                size=fm.Vector3(x=2 * radius_m, y=2 * radius_m, z=height_m),
                                bottom_scale=1.0, top_scale=1.0, color=_colour(rgba))


def mission_scene(unix_s: float, start: dict) -> fm.SceneUpdate:
    """Buoys (radius R_buoy), their orbits and home, from a ``mission_start`` record (with
    ``orbit_radius_m``, which the recorder adds from the plan)."""
    entities = []
    radii = start.get("orbit_radius_m") or [C.ORBIT_RADIUS_M] * len(start["buoy_ids"])
    for bid, (bx, by), r in zip(start["buoy_ids"], start["buoy_xy"], radii):
        a = np.linspace(0.0, 2 * math.pi, ORBIT_POINTS, endpoint=False)
        orbit = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, pose=_pose(0.0, 0.0), thickness=2.0,
                                 scale_invariant=True, color=_colour(ORBIT_RGBA),
                                 points=[fm.Point3(x=bx + r * math.cos(v), y=by + r * math.sin(v), z=0.0) for v in a])
        entities.append(_entity(unix_s, f"buoy/{bid}", cylinders=[_disc(bx, by, C.BUOY_RADIUS_M, BUOY_RGBA)],
                                texts=[_label(bx, by, str(bid), BUOY_RGBA)], lines=[orbit]))
    hx, hy = start["home_xy"]
    entities.append(_entity(unix_s, "home", cubes=[fm.CubePrimitive(pose=_pose(hx, hy, z_m=0.25),
                                                                   size=fm.Vector3(x=0.8, y=0.8, z=0.5),
                                                                   color=_colour(HOME_RGBA))],
                            texts=[_label(hx, hy, "home", HOME_RGBA)]))
    return fm.SceneUpdate(entities=entities)


def reference_scene(unix_s: float, reference) -> fm.SceneUpdate:
    """The locked avoidance reference (x_ref, y_ref, θ_ref) as an arrow; None: removed."""
    if reference is None:
        return fm.SceneUpdate(deletions=[fm.SceneEntityDeletion(timestamp=stamp(unix_s), id="avoid_reference",
                                                                type=fm.SceneEntityDeletionType.MatchingId)])
    x, y, theta = reference
    arrow = fm.ArrowPrimitive(pose=_pose(x, y, theta), shaft_length=3.0, shaft_diameter=0.15, head_length=0.8,
                              head_diameter=0.5, color=_colour(REFERENCE_RGBA))
    return fm.SceneUpdate(entities=[_entity(unix_s, "avoid_reference", arrows=[arrow],
                                            texts=[_label(x, y, "avoidance reference", REFERENCE_RGBA)])])


def _fmt(v, unit: str) -> str:
    return "–" if v is None else f"{v:.1f} {unit}"


def tracks_scene(unix_s: float, tracks: list[dict]) -> fm.SceneUpdate:
    """Every radar target track (``TargetTrack.as_dict()``) as a disc, its velocity as an arrow and
    its CPA / TCPA as a label; the previous tick's tracks are removed."""
    entities = []
    for k in tracks:
        x, y = k["x_m"], k["y_m"]
        text = k["track_id"] if k.get("buoy_index") is not None else (
            f"{k['track_id']} CPA {_fmt(k.get('cpa_m'), 'm')} TCPA {_fmt(k.get('tcpa_s'), 's')}")
        prims = {"cylinders": [_disc(x, y, C.OBSTACLE_RADIUS_M, TRACK_RGBA, 0.3)],
                 "texts": [_label(x, y, text, TRACK_RGBA)]}
        speed = k.get("speed_mps") or 0.0
        if speed > 0.05 and k.get("course_rad") is not None:
            prims["arrows"] = [fm.ArrowPrimitive(pose=_pose(x, y, k["course_rad"], 0.3), shaft_length=max(0.5, speed * 2.0),
                                                 shaft_diameter=0.08, head_length=0.4, head_diameter=0.3,
                                                 color=_colour(TRACK_RGBA))]
        entities.append(_entity(unix_s, f"track/{k['track_id']}", **prims))
    return fm.SceneUpdate(deletions=[fm.SceneEntityDeletion(timestamp=stamp(unix_s),
                                                            type=fm.SceneEntityDeletionType.All)], entities=entities)


def truth_scene(unix_s: float, vessels: list[dict]) -> fm.SceneUpdate:
    """The simulated vessels' true positions (``{"id", "x", "y", "radius_m"}``)."""
    return fm.SceneUpdate(entities=[_entity(unix_s, f"vessel/{v['id']}",
                                            cylinders=[_disc(v["x"], v["y"], v["radius_m"], TRUTH_RGBA, 0.6)],
                                            texts=[_label(v["x"], v["y"], f"{v['id']} (truth)", TRUTH_RGBA)])
                                    for v in vessels])


def log_message(unix_s: float, text: str) -> fm.Log:
    """An event as a Log line: Warning for a loss, a stop, a refusal or a fault, else Info."""
    lower = text.lower()
    level = fm.LogLevel.Warning if any(w in lower for w in WARNING_WORDS) else fm.LogLevel.Info
    return fm.Log(timestamp=stamp(unix_s), level=level, message=text, name="usv-runtime")
