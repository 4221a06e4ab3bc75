# Conflict corpus (issue 10), written by generate.py: 24 vehicles on a circle each to the antipodal slot
version: 1
name: antipodal24
description: "24 vehicles on a circle each to the antipodal slot"
duration_s: 60
dimension: 2
vehicles:
  count: 24
  altitude_m: 10.0
  initial_positions: [[12, 0], [11.59, 3.106], [10.39, 6], [8.485, 8.485], [6, 10.39], [3.106, 11.59], [7.348e-16, 12], [-3.106, 11.59], [-6, 10.39], [-8.485, 8.485], [-10.39, 6], [-11.59, 3.106], [-12, 1.47e-15], [-11.59, -3.106], [-10.39, -6], [-8.485, -8.485], [-6, -10.39], [-3.106, -11.59], [-2.204e-15, -12], [3.106, -11.59], [6, -10.39], [8.485, -8.485], [10.39, -6], [11.59, -3.106]]
graph: {topology: circulant, offsets: [1, 2, 5]}
formation:
  type: piecewise
  blend_s: 15
  assign: none
  shapes:
    - {at_s: 0.0, offsets: [[12, 0], [11.59, 3.106], [10.39, 6], [8.485, 8.485], [6, 10.39], [3.106, 11.59], [7.348e-16, 12], [-3.106, 11.59], [-6, 10.39], [-8.485, 8.485], [-10.39, 6], [-11.59, 3.106], [-12, 1.47e-15], [-11.59, -3.106], [-10.39, -6], [-8.485, -8.485], [-6, -10.39], [-3.106, -11.59], [-2.204e-15, -12], [3.106, -11.59], [6, -10.39], [8.485, -8.485], [10.39, -6], [11.59, -3.106]]}
    - {at_s: 15, offsets: [[-12, -0], [-11.59, -3.106], [-10.39, -6], [-8.485, -8.485], [-6, -10.39], [-3.106, -11.59], [-7.348e-16, -12], [3.106, -11.59], [6, -10.39], [8.485, -8.485], [10.39, -6], [11.59, -3.106], [12, -1.47e-15], [11.59, 3.106], [10.39, 6], [8.485, 8.485], [6, 10.39], [3.106, 11.59], [2.204e-15, 12], [-3.106, 11.59], [-6, 10.39], [-8.485, 8.485], [-10.39, 6], [-11.59, 3.106]]}
reference: {type: zero}
controller: {k: 1.0, gamma: 2.0, c: 1.0}
observer: {type: kalman, position_noise_std_m: 0.02, initial_velocity_std_mps: 0.5}
control_rate_hz: 50.0
setpoint: {mode: acceleration, max_accel_mps2: 3.0, max_speed_mps: 3.0}
safety: {geofence_radius_m: 100.0, max_altitude_m: 30.0, min_separation_m: 1.5}
