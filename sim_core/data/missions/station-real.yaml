# station-dist in the loop a real vehicle sees (as spiral-path-real).
name: station-real
description: "station-dist in the loop a real vehicle sees: raw sensor noise, 20 ms delay, 0.1 s thruster lag"
vehicle: proteo
reference:
  kind: setpoint
  waypoints:
    - position: [3.0, 2.0, 1.0]
duration: 60.0
saturation: true
disturbance: true
loop:
  sensors: raw
  delay: 0.02
  thruster_lag: 0.1
baseline:
  q_scale: 1.0e+6
  q: [100, 1, 100, 1, 100, 90, 100, 1, 100, 1, 100, 90]
  r_scale: 100.0
  r: [0.1, 0.1, 0.1, 1, 1, 1]
