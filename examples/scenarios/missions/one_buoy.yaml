# Buoys and home of the scenario library's 'one_buoy' layout (sitl/scenario_library.py).
buoys:
- id: B1
  position:
    x: 0.0
    y: 50.0
home:
  x: 0.0
  y: 0.0
