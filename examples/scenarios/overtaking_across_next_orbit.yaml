# Scenario library case 'overtaking_across_next_orbit' (sitl/scenario_library.py), for usv-sim-world; the runtime
# flies missions/two_buoys.yaml. Schema: docs/scenario-file.md.
#
# a slower vessel (0.5 m/s) the own ship overtakes on the leg B1 -> B2, its track running 3 m from
# B2 through B2's orbit while the own ship arrives there
mission: missions/two_buoys.yaml
obstacles:
- id: V1
  start:
    x: 3.0
    y: 45.0
  course_deg: 0.0
  speed_mps: 0.5
  behaviour: hold
wind:
  speed_mps: 1.0
  towards_deg: 90.0
duration_s: 300.0
