# spiral-path with the controller a real vehicle runs: a USBL, depth sensor, DVL and AHRS at
# their own rates (sim_core.sensors), an EKF between them and the controller
# (sim_core.navigation), and a lead on the command against the thrusters' lag.
name: spiral-path-nav
description: "spiral-path as a real vehicle flies it: typical sensors at their own rates, an EKF, a lead on the command, 20 ms delay, 0.1 s thruster lag"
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
  sensors: typical
  estimator: ekf
  command: lead
  delay: 0.02
  thruster_lag: 0.1
baseline:
  q_scale: 1.0e+6
  q: [950, 1, 950, 1, 120, 90, 9, 1, 9, 1, 40, 9]
  r_scale: 100.0
  r: [0.01, 0.01, 0.01, 1, 1, 0.1]
