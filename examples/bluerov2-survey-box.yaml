# The BlueROV2 survey (bluerov2-survey.yaml) flown on a box: the Heavy's hull with the box on
# the wrench its thrusters can always deliver (bluerov2-heavy-box), each axis lagged 0.1 s.
# The loop identification models (docs/how-to/identify.md), and the survey as it was flown
# before the thrusters were (docs/results/thrusters.md compares the two). At 0.3 m/s the
# surge drag is 13.7 * 0.3 + 141 * 0.3^2 = 16.8 N, well inside the box's 37.9 N.
name: bluerov2-survey-box
description: BlueROV2 Heavy lawnmower survey at 5 m depth, 0.3 m/s, realistic loop, box thrust
vehicle: bluerov2-heavy-box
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
  thruster_lag: 0.1
# No baseline gains are published for this vehicle: Bryson's rule on the thruster limits and
# these tolerances gives the starting point the tuner has to beat.
baseline:
  rule: bryson
  position: 0.1      # m
  velocity: 0.1      # m/s
  angle_deg: 10.0
  rate_deg: 10.0
