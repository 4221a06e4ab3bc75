# Conflict corpus (issue 10), written by generate.py: a line of homes 10 m apart to a triangle, slots by index: 2 and 3 swap sides
version: 1
name: line_triangle3
description: "a line of homes 10 m apart to a triangle, slots by index: 2 and 3 swap sides"
duration_s: 40
dimension: 2
vehicles:
  count: 3
  altitude_m: 10.0
  initial_positions: [[0, 0], [0, 10], [0, 20]]
graph: {topology: complete}
formation:
  type: constant
  assign: none
  shape: {kind: polygon, radius_m: 5.0}
reference: {type: zero}
controller: {k: 1.0, gamma: 2.0, c: 1.0}
observer: {type: kalman, position_noise_std_m: 0.02, initial_velocity_std_mps: 0.5}
control_rate_hz: 50.0
setpoint: {mode: acceleration, max_accel_mps2: 3.0, max_speed_mps: 3.0}
safety: {geofence_radius_m: 100.0, max_altitude_m: 30.0, min_separation_m: 1.5}
