# Multi-buoy inspection (the paper's §4.2.4 scenario): the boat starts at the origin,
# inspects B1, then B2, and comes back home. Positions are local ENU metres from the
# origin (x east, y north). Schema and limits: docs/mission-file.md.
#
#   y north (m)
#    90 |                    B2 (50, 90)
#       |                 _/
#    60 | B1 (0, 60) __/
#       |  ^
#       |  |  start: head north to B1
#     0 | home (0, 0)  <- finally back home from B2
#       +----------------------------- x east (m)
#       0                    50
#
# Legs: home -> B1 55 m to its orbit (60 m centre to centre), B1 -> B2 58.3 m between
# centres, B2 -> home 102.96 m. Orbits 5 m in radius, far apart (each buoy keeps a
# 6.3 m disc clear: orbit radius + 1.3 m margin).
buoys:                      # visited in this order
  - id: B1
    position: {x: 0.0, y: 60.0}   # metres east, north of the origin
    orbit_radius: 5.0             # metres; the radius the circle policy was trained at
    direction: either             # cw | ccw | either: the runtime chooses
    laps: 1
  - id: B2
    position: {x: 50.0, y: 90.0}
    # orbit_radius, direction and laps take their defaults: 5.0 m, either, 1
home: {x: 0.0, y: 0.0}      # the starting point; omit it to return to wherever the boat starts
# origin: {lat: 22.25, lon: 113.53}   # optional: anchors the local frame on the globe;
#                                     # default: the vehicle's home position
