# Scenario library case 'head_on_leaving_buoy' (sitl/scenario_library.py), for usv-sim-world; the runtime
# flies missions/two_buoys.yaml. Schema: docs/scenario-file.md.
#
# a head-on vessel met just after leaving an inspected buoy (B1) for the next: avoidance starts
# beside an orbit; the vessel gives way too
mission: missions/two_buoys.yaml
obstacles:
- id: V1
  encounter: head_on
  trigger:
    x: 0.0
    y: 44.0
    radius_m: 6.0
  distance_m: 11.0
  speed_mps: 1.0
  assumed_own_speed_mps: 2.0
  behaviour: give_way
wind:
  speed_mps: 1.0
  towards_deg: 90.0
duration_s: 300.0
