# Conflict corpus (issue 10), written by generate.py: a hexagon flocks north at 4 m/s and stops with its lead slot 0.5 m inside the geofence
version: 1
name: fence_flock6
description: "a hexagon flocks north at 4 m/s and stops with its lead slot 0.5 m inside the geofence"
duration_s: 40
dimension: 2
vehicles:
  count: 6
  altitude_m: 10.0
  initial_positions: [[4, 0], [2, 3.464], [-2, 3.464], [-4, 4.899e-16], [-2, -3.464], [2, -3.464]]
graph: {topology: ring}
formation:
  type: constant
  offsets: [[4, 0], [2, 3.464], [-2, 3.464], [-4, 4.899e-16], [-2, -3.464], [2, -3.464]]
reference: {type: piecewise, blend_s: 1.0, segments: [{at_s: 0.0, velocity: [0.0, 0.0]}, {at_s: 1.0, velocity: [4.0, 0.0]}, {at_s: 7.375, velocity: [0.0, 0.0]}]}
controller: {k: 1.0, gamma: 2.0, c: 1.0}
observer: {type: kalman, position_noise_std_m: 0.02, initial_velocity_std_mps: 0.5}
control_rate_hz: 50.0
setpoint: {mode: acceleration, max_accel_mps2: 3.0, max_speed_mps: 5.0}
safety: {geofence_radius_m: 30.0, max_altitude_m: 30.0, min_separation_m: 1.5}
