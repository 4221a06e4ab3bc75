# The paper's experiment 6.2: flocking with a time-varying formation and partial
# information. Only vehicles 1 and 5 know v_d(t); the others estimate it with the
# distributed observer (24), controller (28). The velocity observer is the Kalman
# filter (filterpy), seeded with the first measured position as a real run would be.
# The paper's starting positions put vehicle 5 0.9 m east of vehicle 6 at the same north, but
# 5's hexagon slot is 5.6 m west of 6's: the two cross in the first 0.3 s and pass about 0.1 m
# apart, so `run` warns once ([separation] ... closer than min_separation_m 0.2 m) and `check`
# predicts it. The paper's vehicles are points; keep these positions to reproduce its numbers.
version: 1
name: paper_flocking_kalman
description: "Paper section 6.2: flocking, pins d1 = d5 = 1, distributed reference observer, Kalman observer (swarm-mav default)"
duration_s: 60.0
dimension: 2

vehicles:
  count: 6
  autopilot: px4
  altitude_m: 5.0
  initial_positions:
    - [0.36, 0.9]
    - [1.8, 1.8]
    - [1.8, 2.7]
    - [2.7, 2.7]
    - [2.7, 1.8]
    - [2.7, 0.9]

graph:
  topology: directed-ring

formation:
  type: tanh
  a: 0.25
  b: 6.0
  delta0: [[-1.2, 1.4], [-2, -1.4], [-3.6, 0], [3.6, 0], [2, -1.4], [1.2, 1.4]]
  delta1: [[0.4, -1.4], [-0.4, 1.4], [-0.4, 0], [0.4, 0], [0.4, 1.4], [-0.4, -1.4]]

reference:
  type: tanh-pulse                 # v_d = (0.6 - 0.1 P, 0.2 P), P = tanh(t - 10) - tanh(t - 30)
  base: [0.6, 0.0]
  amplitude: [-0.1, 0.2]
  t_on_s: 10.0
  t_off_s: 30.0
  rate: 1.0
  pins: [1, 5]

controller: {k: 5.0, gamma: 5.0, c: 2.0, mu: 10.0}

observer:
  type: kalman
  initial: measured                # p_hat(0) = first position sample, v_hat(0) = 0
  accel_noise_std_mps2: 1.0        # process noise: Q_discrete_white_noise(var = std^2)
  position_noise_std_m: 0.02       # R = std^2 I
  initial_position_std_m: 0.1
  initial_velocity_std_mps: 0.5

control_rate_hz: 50.0
setpoint: {mode: acceleration, max_accel_mps2: 100.0, max_speed_mps: 10.0}
# The paper's numbers are points, not vehicles: in its first 0.3 s vehicles 5 and 6 pass 9 cm
# apart, under min_separation_m, so the safety filter would act and the reproduction would no
# longer be the paper's. Its missions fly the law alone (filter: off); see docs/theory.md.
safety: {geofence_radius_m: 60.0, max_altitude_m: 20.0, min_separation_m: 0.2, end_action: hold, filter: off}
