# fitted by benchmarks/calibrate_vehicle_models.py; see docs/theory.md
name: arducopter
description: ArduCopter 4.7 SITL quad +, stock copter.parm
pos_p: 1.0
vel_p: 2.0
vel_i: 0.0
vel_pos_p: 0.0
accel_mode: direct
accel_gain: 1.036
drag_per_s: 0.001736
lag_s: 0.04965
delay_s: 0.04
max_accel_mps2: 5.0
max_jerk_mps3: 5.0
vel_accel_limit_mps2: 2.5
vel_error_std_mps: 0.002
vel_error_tau_s: 3.0
wander_std_m: 0.0025
pos_error_std_m: 0.0
pos_error_tau_s: 5.0
telemetry_latency_ms: 0.0
telemetry_jitter_ms: 0.0
fit:
  closed_loop_vel_p: 2.0
  closed_loop_log_rms: 0.2938
  velocity_position_rms_m: 0.04105
  accel_position_rms_m: 0.04253
  vel_p_ci95: 0.009769
  vel_i_ci95: 0.2926
  drag_per_s_ci95: 0.001395
  lag_s_ci95: 0.00265
  vel_pos_p_ci95: 0.2311
  accel_accel_gain: 1.036
  accel_drag_per_s: 1.946e-21
  accel_lag_s: 0.05145
  accel_accel_gain_ci95: 0.005154
  accel_drag_per_s_ci95: 0.005108
  accel_lag_s_ci95: 0.001483
