# spiral-path in the loop a real vehicle sees: raw sensor noise (sim_core.realism), a 20 ms
# control delay (a two-step sample-compute-send chain) and a 0.1 s thruster lag.
name: spiral-path-real
description: "spiral-path in the loop a real vehicle sees: raw sensor noise, 20 ms delay, 0.1 s thruster lag"
vehicle: proteo
reference:
  kind: helix
  radius: 5.0
  period: 60.0
  climb: 0.1
heading: path
start: path
saturation: true
disturbance: true
loop:
  sensors: raw
  delay: 0.02
  thruster_lag: 0.1
baseline:
  q_scale: 1.0e+6
  q: [950, 1, 950, 1, 120, 90, 9, 1, 9, 1, 40, 9]
  r_scale: 100.0
  r: [0.01, 0.01, 0.01, 1, 1, 0.1]
