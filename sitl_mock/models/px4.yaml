# fitted by benchmarks/calibrate_vehicle_models.py; see docs/theory.md
name: px4
description: PX4 v1.18 SIH quad (sihsim_quadx), stock parameters
pos_p: 0.95
vel_p: 1.388
vel_i: 0.3304
accel_mode: direct
accel_gain: 0.927
drag_per_s: 0.882
lag_s: 0.02668
delay_s: 0.16
max_accel_mps2: 3.0
max_jerk_mps3: 8.0
vel_error_std_mps: 0.199
vel_error_tau_s: 3.09
wander_std_m: 1.123
pos_error_std_m: 0.1412
pos_error_tau_s: 3.87
telemetry_latency_ms: 3.0
telemetry_jitter_ms: 5.0
fit:
  velocity_rms_mps: 0.06585
  vel_p_ci95: 0.04773
  vel_i_ci95: 0.02436
  drag_per_s_ci95: 0.05248
  lag_s_ci95: 0.01075
  step_times_s:
  - 0.3
  - 0.64
  - 1.0
  - 2.0
  - 6.0
  step_measured:
  - 0.119
  - 0.491
  - 0.649
  - 0.742
  - 0.838
  step_model:
  - 0.07
  - 0.446
  - 0.625
  - 0.737
  - 0.862
  step_max_abs_error: 0.04895
  accel_velocity_rms_mps: 0.04283
  accel_delay_s: 0.06
  accel_lag_s: 0.1029
  accel_drag_per_s: 0.8907
  accel_accel_gain_ci95: 0.01695
  accel_drag_per_s_ci95: 0.03193
  accel_lag_s_ci95: 0.01109
  hover_wander_std_m: 1.123
  hover_vel_error_std_mps: 0.199
  hover_vel_error_tau_s: 3.09
  hover_pos_error_std_m: 0.1412
  hover_pos_error_tau_s: 3.87
