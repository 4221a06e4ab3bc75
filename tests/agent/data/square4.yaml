# Four vehicles on a complete graph settling into a 4 m square: small enough for end-to-end
# agent tests (one process per vehicle), and any one vehicle can be lost without the rest
# failing the certificate.
version: 1
name: square4
description: "4 agents, complete graph, square formation"
duration_s: 4.0
dimension: 2

vehicles:
  count: 4
  autopilot: px4
  altitude_m: 3.0
  initial_positions:
    - [0.0, 0.0]
    - [3.0, 0.0]
    - [0.0, 3.0]
    - [3.0, 3.0]

graph:
  topology: complete

formation:
  type: constant
  offsets: [[-2, -2], [2, -2], [-2, 2], [2, 2]]

reference:
  type: constant
  velocity: [0.3, 0.0]
  pins: all

controller: {k: 2.0, gamma: 3.0, c: 1.0}

observer:
  type: kalman
  initial: measured

control_rate_hz: 50.0
setpoint: {mode: acceleration, max_accel_mps2: 8.0, max_speed_mps: 5.0, anti_windup: none}  # decentralised: no governor
safety: {geofence_radius_m: 40.0, max_altitude_m: 20.0, min_separation_m: 0.2, end_action: hold, filter: off}  # decentralised: no fleet-wide filter
