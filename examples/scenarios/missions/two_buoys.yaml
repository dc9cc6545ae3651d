# Buoys and home of the scenario library's 'two_buoys' layout (sitl/scenario_library.py).
buoys:
- id: B1
  position:
    x: 0.0
    y: 30.0
- id: B2
  position:
    x: 0.0
    y: 75.0
home:
  x: 0.0
  y: 0.0
