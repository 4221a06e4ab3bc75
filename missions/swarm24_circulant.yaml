# A larger swarm: 24 vehicles on a directed circulant graph (each listens to the
# vehicles 1, 2 and 5 places behind it). A single directed ring of 24 would settle in
# minutes (docs/theory.md §6, scale); the extra offsets make it seconds.
version: 1
name: swarm24_circulant
description: "24 vehicles: ring of radius 14 m morphing into a 5 m grid while flocking north-east"
duration_s: 60.0
dimension: 2

vehicles:
  count: 24
  autopilot: px4
  altitude_m: 10.0
  initial_positions:
    - [0.0, 0.0]
    - [4.0, 0.0]
    - [8.0, 0.0]
    - [12.0, 0.0]
    - [16.0, 0.0]
    - [20.0, 0.0]
    - [0.0, 4.0]
    - [4.0, 4.0]
    - [8.0, 4.0]
    - [12.0, 4.0]
    - [16.0, 4.0]
    - [20.0, 4.0]
    - [0.0, 8.0]
    - [4.0, 8.0]
    - [8.0, 8.0]
    - [12.0, 8.0]
    - [16.0, 8.0]
    - [20.0, 8.0]
    - [0.0, 12.0]
    - [4.0, 12.0]
    - [8.0, 12.0]
    - [12.0, 12.0]
    - [16.0, 12.0]
    - [20.0, 12.0]

graph:
  topology: circulant
  offsets: [1, 2, 5]               # vehicle i receives from i-1, i-2 and i-5 (mod 24)

formation:
  type: piecewise
  blend_s: 10.0
  shapes:
    - at_s: 0.0
      shape: {kind: polygon, radius_m: 14.0}
    - at_s: 25.0
      shape: {kind: grid, spacing_m: 5.0, columns: 6}

reference:
  type: piecewise
  blend_s: 5.0
  segments:
    - {at_s: 0.0, velocity: [0.0, 0.0]}
    - {at_s: 10.0, velocity: [0.5, 0.5]}
    - {at_s: 45.0, velocity: [0.0, 0.0]}
  pins: [1, 7, 13, 19]

controller: {k: 2.0, gamma: 4.0, c: 2.0, mu: 5.0}

observer:
  type: kalman
  initial: measured
  accel_noise_std_mps2: 1.0
  position_noise_std_m: 0.02
  initial_position_std_m: 0.1
  initial_velocity_std_mps: 0.5

control_rate_hz: 50.0
setpoint: {mode: acceleration, max_accel_mps2: 4.0, max_speed_mps: 4.0}
safety: {geofence_radius_m: 120.0, max_altitude_m: 30.0, min_separation_m: 1.0, end_action: hold}
