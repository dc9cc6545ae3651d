# Scenario library case 'busy_orbit' (sitl/scenario_library.py), for usv-sim-world; the runtime
# flies missions/one_buoy.yaml. Schema: docs/scenario-file.md.
#
# while the own ship circles B1: a vessel crossing the orbit eastwards that gives way, one
# crossing westwards that ignores its duty, and one lingering at the radar's edge
mission: missions/one_buoy.yaml
obstacles:
- id: V1
  start:
    x: -30.0
    y: 52.5
  course_deg: 90.0
  speed_mps: 1.0
  behaviour: give_way
- id: V2
  start:
    x: 35.0
    y: 47.0
  course_deg: 270.0
  speed_mps: 1.0
  behaviour: ignore
- id: V3
  start:
    x: 15.5
    y: 50.0
  course_deg: 0.0
  speed_mps: 0.05
  behaviour: hold
wind:
  speed_mps: 1.0
  towards_deg: 90.0
duration_s: 300.0
