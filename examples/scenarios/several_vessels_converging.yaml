# Scenario library case 'several_vessels_converging' (sitl/scenario_library.py), for usv-sim-world; the runtime
# flies missions/one_buoy.yaml. Schema: docs/scenario-file.md.
#
# three vessels at once on collision courses on the first leg: head-on (gives way), from starboard
# (stands on, holds) and from port (gives way late)
mission: missions/one_buoy.yaml
obstacles:
- id: V1
  encounter: head_on
  trigger:
    x: 0.0
    y: 12.0
    radius_m: 3.0
  distance_m: 11.0
  speed_mps: 1.0
  assumed_own_speed_mps: 2.0
  behaviour: give_way
- id: V2
  encounter: right_crossing
  trigger:
    x: 0.0
    y: 12.0
    radius_m: 3.0
  distance_m: 12.0
  speed_mps: 1.0
  assumed_own_speed_mps: 2.0
  behaviour: hold
- id: V3
  encounter: left_crossing
  trigger:
    x: 0.0
    y: 12.0
    radius_m: 3.0
  distance_m: 12.0
  speed_mps: 1.0
  assumed_own_speed_mps: 2.0
  behaviour: late
wind:
  speed_mps: 1.0
  towards_deg: 90.0
duration_s: 300.0
