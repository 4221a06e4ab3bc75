# The paper's experiment 6.1 (Montanez-Molina et al., Entropy 2023, 25(6), 834):
# time-varying formation on a directed ring of six double integrators, no velocity
# measurements (Luenberger observer (18)), controller (19). Values are docs/theory.md §7.
# The paper's starting positions put vehicle 5 0.9 m east of vehicle 6 at the same north, but
# 5's hexagon slot is 5.6 m west of 6's: the two cross in the first 0.3 s and pass about 0.1 m
# apart, so `run` warns once ([separation] ... closer than min_separation_m 0.2 m) and `check`
# predicts it. The paper's vehicles are points; keep these positions to reproduce its numbers.
version: 1
name: paper_formation
description: "Paper section 6.1: hexagon -> line morph on a directed ring, Luenberger observer"
duration_s: 20.0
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
  topology: directed-ring          # vehicle i listens to i-1, vehicle 1 to vehicle 6

formation:
  type: tanh                       # delta0 + delta1 tanh(a t - b)
  a: 0.25
  b: 6.0
  delta0: [[-1.2, 1.4], [-2, -1.4], [-3.6, 0], [3.6, 0], [2, -1.4], [1.2, 1.4]]
  delta1: [[0.4, -1.4], [-0.4, 1.4], [-0.4, 0], [0.4, 0], [0.4, 1.4], [-0.4, -1.4]]

reference:
  type: zero                       # formation only: v_d = 0
  pins: all

controller: {k: 5.0, gamma: 5.0, c: 2.0}

observer:
  type: luenberger
  initial: zero                    # the paper: p_hat(0) = v_hat(0) = 0
  xi1: 6.0
  xi2: 5.0

control_rate_hz: 50.0
setpoint: {mode: acceleration, max_accel_mps2: 100.0, max_speed_mps: 10.0}
# The paper's numbers are points, not vehicles: in its first 0.3 s vehicles 5 and 6 pass 9 cm
# apart, under min_separation_m, so the safety filter would act and the reproduction would no
# longer be the paper's. Its missions fly the law alone (filter: off); see docs/theory.md.
safety: {geofence_radius_m: 30.0, max_altitude_m: 20.0, min_separation_m: 0.2, end_action: hold, filter: off}
