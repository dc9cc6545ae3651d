# Scenario library case 'left_crossing_give_way' (sitl/scenario_library.py), for usv-sim-world; the runtime
# flies missions/one_buoy.yaml. Schema: docs/scenario-file.md.
#
# left-crossing encounter on the first leg, spawned just outside radar range on a collision
# course. Its duty: it gives way: it has the own ship on its starboard side (rule 15), the own
# ship stands on; here it acts as COLREGs require of it, early and by a large starboard turn
mission: missions/one_buoy.yaml
obstacles:
- id: V1
  encounter: left_crossing
  trigger:
    x: 0.0
    y: 12.0
    radius_m: 3.0
  distance_m: 11.0
  speed_mps: 1.0
  assumed_own_speed_mps: 2.0
  behaviour: give_way
wind:
  speed_mps: 1.0
  towards_deg: 90.0
duration_s: 300.0
