# A lawnmower survey for the BlueROV2 Heavy: three 8 m legs 2 m apart at 5 m depth, joined by
# semicircular turns of 1 m radius, flown at 0.3 m/s with the heading along the path, in the
# loop a real vehicle sees, on the vehicle's eight thrusters. At 0.3 m/s the surge drag is
# 13.7 * 0.3 + 141 * 0.3^2 = 16.8 N, well inside what the thrusters give in surge (129.7 N
# alone, 37.9 N whatever the sway and yaw demands). The allocation is ArduSub's kind (scale:
# the pseudo-inverse mix, scaled down together when a thruster would pass its limit), the
# one the vehicle's own autopilot flies; each thruster lags 0.1 s (the vehicle file).
name: bluerov2-survey
description: BlueROV2 Heavy lawnmower survey at 5 m depth, 0.3 m/s, realistic loop
vehicle: bluerov2-heavy
reference:
  kind: lawnmower
  legs: 3
  length: 8.0
  spacing: 2.0
  turn_radius: 1.0
  speed: 0.3
  depth: 5.0
  origin: [0.0, 0.0]
  bearing_deg: 0.0
  side: right
heading: path
start: path
saturation: true
loop:
  sensors: raw
  delay: 0.02
  allocation: scale
# No baseline gains are published for this vehicle: Bryson's rule on the thruster limits and
# these tolerances gives the starting point the tuner has to beat.
baseline:
  rule: bryson
  position: 0.1      # m
  velocity: 0.1      # m/s
  angle_deg: 10.0
  rate_deg: 10.0
