# Twelve vehicles flocking in a time-varying formation with partial information, the paper's
# section 6.2 scaled up: only vehicles 1 and 7 know v_d(t); the others estimate it with the
# distributed observer (24). Each vehicle hears the vehicles 1, 2 and 4 places behind it, so the
# law is as distributed as the paper's ring but settles in seconds. Made for decentralised flight
# (`swarm-mav run missions/flocking12.yaml --agents`), and flies centrally as well.
version: 1
name: flocking12
description: "12 vehicles: a circle of radius 6 m morphing into a V while flocking, pins 1 and 7"
duration_s: 40.0
dimension: 2

vehicles:
  count: 12
  autopilot: px4
  altitude_m: 5.0
  initial_positions:
    - [0.0, 0.0]
    - [3.0, 0.0]
    - [6.0, 0.0]
    - [9.0, 0.0]
    - [0.0, 3.0]
    - [3.0, 3.0]
    - [6.0, 3.0]
    - [9.0, 3.0]
    - [0.0, 6.0]
    - [3.0, 6.0]
    - [6.0, 6.0]
    - [9.0, 6.0]

graph:
  topology: circulant
  offsets: [1, 2, 4]

formation:
  type: piecewise
  blend_s: 8.0
  shapes:
    - at_s: 0.0
      shape: {kind: polygon, radius_m: 6.0}
    - at_s: 18.0                   # a V (spacing 2.5 m, 90 degrees), slots assigned so no paths cross
      offsets: [[5.303, -0.884], [3.536, 0.884], [1.768, 2.652], [0.0, 4.419], [-3.536, 7.955],
                [-5.303, 9.723], [-1.768, 6.187], [-3.536, -9.723], [-1.768, -7.955], [0.0, -6.187],
                [1.768, -4.419], [3.536, -2.652]]

reference:
  type: tanh-pulse                 # v_d = (0.6 - 0.1 P, 0.2 P), P = tanh(t - 10) - tanh(t - 30)
  base: [0.6, 0.0]
  amplitude: [-0.1, 0.2]
  t_on_s: 10.0
  t_off_s: 30.0
  rate: 1.0
  pins: [1, 7]

# gentler than the paper's: the PX4 model's delay margin is 0.38 s (0.10 s at k 2, gamma 4, c 2), so
# neighbour data a few ticks old (Zenoh, a dropped state) does not make the formation ring
controller: {k: 1.0, gamma: 3.0, c: 1.0, mu: 5.0}

observer:
  type: kalman
  initial: measured
  accel_noise_std_mps2: 1.0
  position_noise_std_m: 0.02
  initial_position_std_m: 0.1
  initial_velocity_std_mps: 0.5

# 10 Hz: twelve agents, the mock and the router share two cores in real time (`run --agents`),
# with other work on them; at 20-25 Hz a loaded machine starved them. The central run flies the
# same rate. PX4 offboard needs setpoints above 2 Hz.
control_rate_hz: 10.0
setpoint: {mode: acceleration, max_accel_mps2: 5.0, max_speed_mps: 5.0, anti_windup: none}  # decentralised: no governor
safety: {geofence_radius_m: 80.0, max_altitude_m: 20.0, min_separation_m: 0.5, end_action: hold, filter: off}  # decentralised: no fleet-wide filter
