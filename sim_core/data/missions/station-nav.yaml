# station-dist with the controller a real vehicle runs: a USBL, depth sensor, DVL and AHRS at
# their own rates (sim_core.sensors), an EKF between them and the controller
# (sim_core.navigation), and a lead on the command against the thrusters' lag.
name: station-nav
description: "station-dist as a real vehicle flies it: typical sensors at their own rates, an EKF, a lead on the command, 20 ms delay, 0.1 s thruster lag"
vehicle: proteo
reference:
  kind: setpoint
  waypoints:
    - position: [3.0, 2.0, 1.0]
duration: 60.0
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
  q: [100, 1, 100, 1, 100, 90, 100, 1, 100, 1, 100, 90]
  r_scale: 100.0
  r: [0.1, 0.1, 0.1, 1, 1, 1]
