"""``usv-demo``: a short run of the simulated world, with no trained policy and no torch.

A boat steers towards a buoy with a plain proportional course controller while an
obstacle vessel crosses its bow from starboard; every control period the radar is
ray-cast and encoded into the §3.3.3 radar image. Writes a PNG with the chart
(trajectories), the radar scan at the closest approach and the encoded image there.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from runtime import constants as C
from runtime import observations as ob
from runtime.conventions import clip_rudder
from runtime.radar_image import RadarImageEncoder
from sitl import vessel as V
from runtime.plot import mission_chart
from sitl.radar import beam_angles, cast_radar
from sitl.world import buoys, obstacle_vessels


def simulate(duration_s: float = 30.0, wind_speed_mps: float = 1.0):
    """Run the scenario; returns a dict of time series."""
    params = V.VesselParams(wind_speed_mps=wind_speed_mps, wind_direction_rad=0.0)
    state = V.make_state(x=0.0, y=0.0, psi=math.pi / 2, u=params.hull_speed_mps, n=1)
    buoy_xy = np.array([[[8.0, 50.0]]])
    objects_static = buoys(buoy_xy)
    # obstacle on a collision course from starboard: it reaches (0, 24) when the boat does
    t_meet = 12.0
    obstacle = obstacle_vessels(np.array([[[0.0 + 1.2 * t_meet, 24.0]]]), np.array([[math.pi]]), np.array([[1.2]]))
    angles = beam_angles(C.RADAR_BEAMS)
    encoder = RadarImageEncoder()
    steps = int(duration_s / V.CONTROL_PERIOD_S)
    log = {k: [] for k in ("t", "xy", "obstacle_xy", "ranges", "image", "clearance", "heading")}
    for k in range(steps):
        objects = objects_static.concat(obstacle)
        ranges = cast_radar(state[:, :2], state[:, V.PSI], objects.centers_xy, objects.radii_m, active=objects.active)
        image = encoder.encode(ranges[0], angles, float(state[0, V.PSI]))
        vx, vy = V.world_velocity(state, params)
        bearing, d_g = ob.goal_bearing(state[0, V.X], state[0, V.Y], *buoy_xy[0, 0])
        theta_e = ob.heading_error(ob.course_over_ground(vx[0], vy[0], state[0, V.PSI]), bearing)
        if d_g < C.ORBIT_RADIUS_M:
            break
        rudder = float(clip_rudder(-1.2 * theta_e - 0.4 * state[0, V.R]))
        log["t"].append(k * V.CONTROL_PERIOD_S)
        log["xy"].append(state[0, :2].copy())
        log["obstacle_xy"].append(obstacle.centers_xy[0, 0].copy())
        log["ranges"].append(ranges[0])
        log["image"].append(image)
        log["clearance"].append(float(obstacle.clearance_m(state[:, :2])[0]))
        log["heading"].append(float(state[0, V.PSI]))
        state = V.step(state, params, rudder)
        obstacle = obstacle.advanced(V.CONTROL_PERIOD_S)
    log["buoy_xy"] = buoy_xy[0, 0]
    return log


def _scan_panel(ranges, heading, size=280):
    """The raw scan as points around the own ship, north up."""
    img = np.full((size, size, 3), 255, np.uint8)
    c, s = size / 2, size / (2 * C.RADAR_RANGE_M)
    cv2.circle(img, (int(c), int(c)), int(C.RADAR_RANGE_M * s), (200, 200, 200), 1)
    ang = beam_angles(len(ranges)) + heading
    hit = ranges < C.RADAR_RANGE_M
    for a, r in zip(ang[hit], ranges[hit]):
        cv2.circle(img, (int(c + r * s * math.cos(a)), int(c - r * s * math.sin(a))), 1, (0, 0, 200), -1)
    cv2.putText(img, "radar scan (north up)", (8, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def write_png(log, path: Path) -> None:
    i = int(np.argmin(log["clearance"]))
    encoded = cv2.cvtColor(cv2.resize(log["image"][i], (280, 280), interpolation=cv2.INTER_NEAREST), cv2.COLOR_GRAY2BGR)
    cv2.putText(encoded, "encoded radar image", (8, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    right = np.vstack([_scan_panel(log["ranges"][i], log["heading"][i]), encoded])
    chart = mission_chart([(x, y, "goal") for x, y in log["xy"]], [("buoy", *log["buoy_xy"], C.ORBIT_RADIUS_M)],
                          log["xy"][0], obstacles=[np.array(log["obstacle_xy"])],
                          title="usv-demo: proportional course controller (no policy, no avoidance)",
                          lines=[f"closest approach to the obstacle {min(log['clearance']):.2f} m; radar at that moment on the right"])
    left = chart.image
    right = cv2.resize(right, (int(right.shape[1] * left.shape[0] / right.shape[0]), left.shape[0]),
                       interpolation=cv2.INTER_NEAREST)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.hstack([left, right])):
        raise OSError(f"could not write {path}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="usv-demo", description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("out/demo.png"), help="PNG to write (default out/demo.png)")
    parser.add_argument("--duration", type=float, default=40.0, help="simulated seconds (default 40)")
    parser.add_argument("--wind", type=float, default=1.0, help="wind speed towards east, m/s (default 1.0)")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    log = simulate(args.duration, args.wind)
    for k in range(0, len(log["t"]), 25):
        x, y = log["xy"][k]
        print(f"t={log['t'][k]:5.1f} s  boat ({x:6.1f}, {y:6.1f}) m  obstacle clearance {log['clearance'][k]:5.1f} m  "
              f"radar returns {(log['ranges'][k] < C.RADAR_RANGE_M).sum():3d}")
    write_png(log, args.out)
    print(f"simulated {log['t'][-1]:.1f} s in {time.perf_counter() - t0:.2f} s wall; closest approach to the obstacle "
          f"{min(log['clearance']):.2f} m (surface to own-ship centre); wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
