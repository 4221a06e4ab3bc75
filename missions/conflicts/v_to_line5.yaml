# Conflict corpus (issue 10), written by generate.py: a V to a line with explicit slots that cross
version: 1
name: v_to_line5
description: "a V to a line with explicit slots that cross"
duration_s: 40
dimension: 2
vehicles:
  count: 5
  altitude_m: 10.0
  initial_positions: [[0, 0], [-3, 3], [-3, -3], [-6, 6], [-6, -6]]
graph: {topology: complete}
formation:
  type: piecewise
  blend_s: 8
  assign: none
  shapes:
    - {at_s: 0.0, offsets: [[0, 0], [-3, 3], [-3, -3], [-6, 6], [-6, -6]]}
    - {at_s: 8, offsets: [[-3, 0], [-3, -4], [-3, 4], [-3, -8], [-3, 8]]}
reference: {type: zero}
controller: {k: 1.0, gamma: 2.0, c: 1.0}
observer: {type: kalman, position_noise_std_m: 0.02, initial_velocity_std_mps: 0.5}
control_rate_hz: 50.0
setpoint: {mode: acceleration, max_accel_mps2: 3.0, max_speed_mps: 3.0}
safety: {geofence_radius_m: 100.0, max_altitude_m: 30.0, min_separation_m: 1.5}
