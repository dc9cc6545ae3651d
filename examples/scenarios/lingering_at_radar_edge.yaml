# Scenario library case 'lingering_at_radar_edge' (sitl/scenario_library.py), for usv-sim-world; the runtime
# flies missions/one_buoy.yaml. Schema: docs/scenario-file.md.
#
# vessels on the edge of the 10 m radar range: two drifting 15.5 m beside B1 (9.75 m from the
# orbit's nearest point to their surface) and one pacing the first leg 10.5 m abeam at the own
# ship's speed: returns that come and go without closing
mission: missions/one_buoy.yaml
obstacles:
- id: V1
  start:
    x: 15.5
    y: 50.0
  course_deg: 0.0
  speed_mps: 0.05
  behaviour: hold
- id: V2
  start:
    x: -15.5
    y: 52.0
  course_deg: 180.0
  speed_mps: 0.05
  behaviour: hold
- id: V3
  start:
    x: 10.5
    y: 0.0
  course_deg: 0.0
  speed_mps: 2.0
  behaviour: hold
wind:
  speed_mps: 1.0
  towards_deg: 90.0
duration_s: 300.0
