# The paper's §4.2.4 multi-buoy scenario for the world simulator (usv-sim-world): the buoys of
# buoys.yaml, a head-on encounter on the way to the first buoy and a right-crossing encounter
# on the way to the second, each spawned "just outside the radar's detection range" when the
# boat passes a trigger point on the leg; wind 1.0 m/s towards east ("to the right").
# Schema: docs/scenario-file.md. Angles are compass degrees (clockwise from north).
#
#   y north (m)
#    90 |                      B2 (50, 90)
#       |         O2 trigger  /
#    70 |         (20, 70) __/       right-crossing: O2 comes from the boat's starboard
#    60 | B1 (0, 60)
#       |  |
#    20 |  O1 trigger (0, 20)        head-on: O1 spawns 11 m dead ahead, coming south
#     0 | home (0, 0)
#       +------------------------------- x east (m)
#
# Spawn distance 11 m centre to centre: with the 0.75 m hull radius the obstacle's surface is
# 10.25 m away, just beyond the 10 m radar range, so it appears on the radar a moment later.
# The geometry is a collision course (miss 0) with the own ship's heading at the trigger and a
# nominal own speed of 2 m/s (sitl.world.collision_course_start, as in avoidance training).
mission: buoys.yaml            # buoys (and origin, if any) shared with the runtime's mission
obstacles:
  - id: O1
    encounter: head_on
    trigger: {x: 0.0, y: 60.0, radius_m: 30.0}    # 30 m before B1: any approach path crosses this circle
    distance_m: 11.0
    speed_mps: 1.0
    radius_m: 0.75
    assumed_own_speed_mps: 2.0
  - id: O2
    encounter: right_crossing
    trigger: {x: 50.0, y: 90.0, radius_m: 32.0}   # 32 m before B2, i.e. on the leg B1 -> B2
    distance_m: 11.0
    speed_mps: 1.0
    radius_m: 0.75
    assumed_own_speed_mps: 2.0
radar: {beams: 360, range_m: 10.0, rate_hz: 10.0, frame_id: radar}   # Table 1: 360 beams, 10 m
wind: {speed_mps: 1.0, towards_deg: 90.0}   # recorded here; passed to the mock autopilot by its launcher
duration_s: 600.0                            # vehicle seconds; --duration overrides
