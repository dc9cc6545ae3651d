# The multi-buoy scenario of examples/buoys.yaml (the paper's §4.2.4) with geodetic
# positions (WGS-84 degrees). With the explicit origin below the buoys sit where they do
# in buoys.yaml: B1 60 m north of the origin, B2 50 m east and 90 m north; home is the
# origin itself. Schema and limits: docs/mission-file.md.
origin: {lat: 22.25, lon: 113.53}   # the local frame's (0, 0); without it, the vehicle's home
buoys:                              # visited in this order
  - id: B1
    position: {lat: 22.2505418, lon: 113.5300000}   # ~ (x 0, y 60) m from the origin
    orbit_radius: 5.0               # metres
    direction: either               # cw | ccw | either
    laps: 1
  - id: B2
    position: {lat: 22.2508128, lon: 113.5304851}   # ~ (x 50, y 90) m from the origin
home: {lat: 22.25, lon: 113.53}     # back to the origin; omit to return to where the boat starts
