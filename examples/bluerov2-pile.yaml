# A pile inspection for the BlueROV2 Heavy: two turns of a helix of 1.5 m radius around a
# pile, descending 0.5 m a turn from 2 m depth, a turn in 45 s (0.21 m/s along the path),
# the heading along the path, in the loop a real vehicle sees, on the vehicle's eight
# thrusters (ArduSub's kind of allocation, each thruster lagging 0.1 s: the vehicle file).
# The survey's other mission in benchmarks/warm_start.py: the same vehicle, loop and
# tolerances, another path.
name: bluerov2-pile
description: BlueROV2 Heavy pile inspection, a descending helix of 1.5 m radius, realistic loop
vehicle: bluerov2-heavy
reference:
  kind: helix
  radius: 1.5
  period: 45.0
  climb: 0.0111     # m/s, deeper: 0.5 m a turn
  centre: [0.0, 0.0, 2.0]
heading: path
start: path
duration: 90.0
saturation: true
loop:
  sensors: raw
  delay: 0.02
  allocation: scale
baseline:
  rule: bryson
  position: 0.1      # m
  velocity: 0.1      # m/s
  angle_deg: 10.0
  rate_deg: 10.0
