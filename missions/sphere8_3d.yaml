# A 3D mission (dimension 3: north, east, down): eight vehicles take a sphere, then a
# staggered octagon, while drifting east. z is a formation axis, not held.
version: 1
name: sphere8_3d
description: "8 vehicles in 3D: sphere of radius 4 m, then an octagon with alternating heights"
duration_s: 40.0
dimension: 3

vehicles:
  count: 8
  autopilot: ardupilot
  altitude_m: 8.0
  initial_positions:            # mission frame NED: z = -8 is 8 m up
    - [0.0, 0.0, -8.0]
    - [2.0, 0.0, -8.0]
    - [4.0, 0.0, -8.0]
    - [6.0, 0.0, -8.0]
    - [8.0, 0.0, -8.0]
    - [10.0, 0.0, -8.0]
    - [12.0, 0.0, -8.0]
    - [14.0, 0.0, -8.0]

graph:
  topology: ring                # undirected ring

formation:
  type: piecewise
  blend_s: 6.0
  shapes:
    - at_s: 0.0
      shape: {kind: sphere, radius_m: 4.0}
    - at_s: 20.0
      shape: {kind: polygon, radius_m: 5.0, z_step_m: 2.0}

reference:
  type: constant
  velocity: [0.0, 0.4, 0.0]
  pins: all

controller: {k: 3.0, gamma: 4.0, c: 2.0}

observer:
  type: kalman
  initial: measured
  accel_noise_std_mps2: 1.0
  position_noise_std_m: 0.02

control_rate_hz: 50.0
setpoint: {mode: velocity, max_accel_mps2: 4.0, max_speed_mps: 4.0}
safety: {geofence_radius_m: 80.0, max_altitude_m: 25.0, min_separation_m: 1.0, end_action: land}
